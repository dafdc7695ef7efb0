"""What the emulator's process shells share: Zenoh sessions, key expressions, the receive path.

Thin by design: options in, a session out; payloads in, checked messages out
(through :mod:`swarm.wire`), with every rejected payload counted. The laws stay
in :mod:`swarm`.
"""
