"""Decoding framed MAVLink records whose CRC the log reader has already checked.

pymavlink's ``MAVLink.decode`` re-frames the packet, recomputes the CRC and builds the message
through generic code; for the high-rate, array-free messages a log replay is made of (ATTITUDE at
50 Hz is half of a sortie) unpacking the payload with the message class's own ``struct`` and
calling its constructor is several times cheaper and gives the same object. Anything else (arrays,
strings, MAVLink 1 frames, signed frames) goes through pymavlink unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from typing import Any

HEADER_V2 = 10


def make_decoder(mod: Any, fast_ids: Collection[int]) -> Callable[[bytes], Any]:
    """A function raw packet -> pymavlink message for dialect module ``mod``."""
    mav = mod.MAVLink(None)
    fast = {}
    for msgid in fast_ids:
        cls = mod.mavlink_map.get(msgid)
        if cls is not None and sum(cls.lengths) == len(cls.lengths) and b"s" not in cls.native_format:
            # pymavlink cuts a char[] field at its first NUL before the constructor sees it
            fast[msgid] = (cls, cls.unpacker, cls.unpacker.size, cls.orders, "s" not in cls.unpacker.format)
    header = mod.MAVLink_header

    def decode(raw: bytes) -> Any:
        if raw[0] == 0xFD and not raw[2] & 1:
            msgid = raw[7] | raw[8] << 8 | raw[9] << 16
            entry = fast.get(msgid)
            if entry is not None:
                cls, unpacker, size, orders, plain = entry
                n = raw[1]
                payload = raw[HEADER_V2:HEADER_V2 + n]
                if n < size:
                    payload = payload + bytes(size - n)  # MAVLink 2 drops trailing zero bytes
                t = unpacker.unpack(payload[:size])
                m = cls(*(t[o] for o in orders)) if plain else \
                    cls(*(v.rstrip(b"\0") if type(v) is bytes else v for v in (t[o] for o in orders)))
                m._msgbuf = bytearray(raw)
                m._payload = raw[6:-2]
                m._header = header(msgid, raw[2], raw[3], n, raw[4], raw[5], raw[6])
                return m
        return mav.decode(bytearray(raw))

    return decode
