"""The MAVLink bridges: ground stations watch the swarm (:mod:`swarm.bridge.gcs`), real vehicles join it.

Thin shells over :mod:`swarm.mavlink` that speak MAVLink 2 through pymavlink on
one side and the swarm's Zenoh keys on the other (docs/mavlink.md).
"""

import os

os.environ.setdefault("MAVLINK20", "1")  # pymavlink picks the protocol version when its dialect is first loaded
