"""What both bridges do with a MAVLink link: open it (signed or not), read it a datagram at a time, name what
it refused, and keep a receiving thread on it."""

from __future__ import annotations

import hashlib
import select
import threading
import time
from collections.abc import Callable

from pymavlink import mavutil

mav = mavutil.mavlink


def open_link(url: str, system: int, component: int, key: bytes | None):
    """A pymavlink connection on ``url`` speaking as ``system``/``component``; with ``key``, MAVLink 2 signing
    (everything sent signed; unsigned messages taken only as :func:`allow_unsigned` says)."""
    conn = mavutil.mavlink_connection(
        url, source_system=system, source_component=component, dialect="ardupilotmega", robust_parsing=True
    )
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned)
    return conn


def receive(conn, timeout: float) -> list:
    """The messages of the next datagram (or stream bytes) within ``timeout`` s; bad bytes as BAD_DATA.

    Over UDP a frame never spans datagrams, so what a datagram leaves unparsed is
    dropped before the next: a garbage datagram that looks like the start of a
    frame must not swallow the good one after it.
    """
    if not select.select([conn.fd], [], [], timeout)[0]:
        return []
    try:
        data = conn.recv()
    except OSError:
        return []
    if not data:
        return []
    parser = conn.mav
    if isinstance(conn, mavutil.mavudp):
        parser.buf, parser.buf_index, parser.have_prefix_error = bytearray(), 0, False
        parser.expected_length = mav.HEADER_LEN_V1 + 2
    try:
        return parser.parse_buffer(data) or []
    except Exception:  # pymavlink raises on some malformed input; none of it may end the bridge
        return [mav.MAVLink_bad_data(bytes(data), "unparsable")]


def allow_unsigned(parser, msg_id: int) -> bool:
    """With signing on, the messages taken unsigned: a station's heartbeat and its radio's status only."""
    return msg_id in (mav.MAVLINK_MSG_ID_HEARTBEAT, mav.MAVLINK_MSG_ID_RADIO_STATUS)


def signing_key(text: str) -> bytes:
    """A signing key from a key file's text: 64 hex digits (the key), or a passphrase as MAVProxy's
    ``signing setup`` takes it (the key is its SHA-256)."""
    line = text.strip().splitlines()[0].strip() if text.strip() else ""
    if not line:
        raise ValueError("the key file is empty")
    if len(line) == 64 and all(c in "0123456789abcdefABCDEF" for c in line):
        return bytes.fromhex(line)
    return hashlib.sha256(line.encode()).digest()


def receiving(
    conn,
    stop: threading.Event,
    lock: threading.Lock,
    handle: Callable[[object, float], None],
    name: str,
    fail: Callable[[BaseException], None],
) -> threading.Thread:
    """A started thread that hands every message of ``conn`` to ``handle(msg, now)`` under ``lock`` until
    ``stop``; an exception ends it, handed to ``fail`` (which stops the process with it: never silently)."""

    def loop() -> None:
        try:
            while not stop.is_set():
                msgs = receive(conn, 0.05)
                if msgs:
                    with lock:
                        for msg in msgs:
                            handle(msg, time.monotonic())
        except BaseException as exc:
            fail(exc)

    thread = threading.Thread(target=loop, name=name, daemon=True)
    thread.start()
    return thread
