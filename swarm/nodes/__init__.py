"""The swarm's processes as pure state machines ("sans-I/O", as h11 and wsproto are).

A node is fed checked messages, liveliness changes and the time, and returns the
:mod:`effects <swarm.nodes.effects>` a shell must carry out: messages to put, keys
to follow, questions to ask, lines to log. It imports no Zenoh, reads no clock and
starts no thread, so the protocol is tested by feeding it, in milliseconds; the
shells (``swarm.agents``, ...) only connect it to Zenoh.
"""
