"""Decoding framed MAVLink records whose CRC the log reader has already checked.

pymavlink's ``MAVLink.decode`` re-frames the packet, recomputes the CRC and builds the message
through generic code and a constructor that sets a dozen attributes: about 5 us a message, most
of a log replay's decode time (ATTITUDE at 50 Hz is half of a sortie). For the array- and
string-free messages the pipeline reads, :func:`make_decoder` builds a :class:`LightMessage`
instead: a tuple of the payload's values as ``struct`` unpacks them, followed by the packet,
with the field names as C-level getters (as :func:`collections.namedtuple` makes them) and the
``get_*``, ``to_dict`` and class attributes pymavlink's messages have. Its fields equal
pymavlink's one by one (the same unpacker, the same zero-fill of a truncated MAVLink 2 payload,
the same cut of a long one); the packet gives the header. :meth:`LightMessage.pymavlink` gives
pymavlink's own object for anything else. There is deliberately no ``__getattr__`` fallback to
it: a class with one makes every attribute read slower, fields included. Other ids, MAVLink 1
frames and signed frames go through pymavlink unchanged.
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Callable, Collection
from typing import Any

HEADER_V2 = 10
_EXTRA = "packet"  # the name of the tuple's last item, the raw packet


class LightMessage(tuple):
    """A decoded MAVLink 2 message: its fields in wire order, then the packet (bytes).

    Subclassed once per message id by :func:`light_class`, which sets the class attributes
    pymavlink's message class has (``fieldnames``, ``unpacker``...) and ``_pymavlink_decoder``.
    The packet stands for pymavlink's ``_msgbuf``; the payload (bytes 6 to the CRC, as pymavlink
    slices it) and the header are read off it when asked for. Two compare as tuples: equal when
    their fields and packets are.
    """

    __slots__ = ()
    msgname: str
    fieldnames: list[str]
    _msgid: int
    _header_class: Any
    _pymavlink_decoder: Any

    def get_type(self) -> str:
        return self.msgname

    def get_msgId(self) -> int:  # noqa: N802 (pymavlink's name)
        return self._msgid

    def get_msgbuf(self) -> bytes:
        return self[-1]

    def get_payload(self) -> bytes:
        return self[-1][6:-2]

    def get_srcSystem(self) -> int:  # noqa: N802
        return self[-1][5]

    def get_srcComponent(self) -> int:  # noqa: N802
        return self[-1][6]

    def get_seq(self) -> int:
        return self[-1][4]

    def get_crc(self) -> int:
        raw = self[-1]
        return raw[-2] | raw[-1] << 8

    def get_signed(self) -> bool:
        return False  # signed frames are decoded by pymavlink

    def get_link_id(self) -> None:
        return None

    def get_fieldnames(self) -> list[str]:
        return self.fieldnames

    def get_header(self) -> Any:
        raw = self[-1]
        return self._header_class(self._msgid, raw[2], raw[3], raw[1], raw[4], raw[5], raw[6])

    @property
    def _header(self) -> Any:
        return self.get_header()

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"mavpackettype": self.msgname}
        for name in self.fieldnames:
            d[name] = getattr(self, name)
        return d

    def pymavlink(self) -> Any:
        """The same message as pymavlink's own class, decoded from the packet."""
        return self._pymavlink_decoder.decode(bytearray(self[-1]))

    def format_attr(self, field: str) -> Any:
        return getattr(self, field)  # no char[] fields: nothing to decode

    def to_json(self) -> str:
        return self.pymavlink().to_json()

    def pack(self, mav: Any, force_mavlink1: bool = False) -> bytes:
        return self.pymavlink().pack(mav, force_mavlink1)

    def __str__(self) -> str:
        return str(self.pymavlink())

    __repr__ = __str__


_CLASS_ATTRS = ("id", "msgname", "fieldnames", "ordered_fieldnames", "fieldtypes", "fielddisplays_by_name",
                "fieldenums_by_name", "fieldunits_by_name", "native_format", "orders", "lengths", "array_lengths",
                "crc_extra", "unpacker", "instance_field", "instance_offset")
"""What pymavlink's message classes carry as class attributes (the MCAP schema reads them)."""


def light_class(cls: Any, header_class: Any, mav: Any) -> type[LightMessage] | None:
    """The LightMessage subclass for pymavlink message class ``cls`` (``header_class`` is the
    dialect's MAVLink_header, ``mav`` a parser for what the light class does not do), or None
    when its fields do not map one to one onto the unpacked values (arrays, char[] strings) or
    a field's name is one the class needs for itself."""
    if sum(cls.lengths) != len(cls.lengths) or "s" in cls.unpacker.format:
        return None
    names = list(cls.ordered_fieldnames)
    taken = set(vars(LightMessage)) | set(_CLASS_ATTRS) | {_EXTRA}
    if any(n in taken or n.startswith("_") for n in names):
        return None
    fields = namedtuple(f"_{cls.msgname}_fields", [*names, _EXTRA])  # the C-level getters
    attrs = {k: getattr(cls, k) for k in _CLASS_ATTRS}
    attrs.update(__slots__=(), _msgid=cls.id, _header_class=header_class, _pymavlink_decoder=mav)
    # LightMessage first: its get_* and __repr__ win over the namedtuple's
    return type(f"Light_{cls.msgname}", (LightMessage, fields), attrs)


def make_decoder(mod: Any, fast_ids: Collection[int]) -> Callable[[bytes], Any]:
    """A function raw packet -> message for dialect module ``mod``: a LightMessage for the
    ``fast_ids`` that have one (unsigned MAVLink 2 frames), pymavlink's message otherwise."""
    mav = mod.MAVLink(None)
    fast = {}
    for msgid in fast_ids:
        cls = mod.mavlink_map.get(msgid)
        light = None if cls is None else light_class(cls, mod.MAVLink_header, mav)
        if light is not None:
            fast[msgid] = (light, light.unpacker, light.unpacker.size)
    new = tuple.__new__

    def decode(raw: bytes) -> Any:
        """A MAVLink 2 payload is unpacked from offset 10 (the header's length): cut at the
        struct's size if longer, zero-filled if MAVLink 2 dropped its trailing zeros."""
        if type(raw) is not bytes:
            raw = bytes(raw)
        if raw[0] == 0xFD and not raw[2] & 1:
            entry = fast.get(raw[7] | raw[8] << 8 | raw[9] << 16)
            if entry is not None:
                light, unpacker, size = entry
                n = raw[1]
                if n >= size:
                    values = unpacker.unpack_from(raw, HEADER_V2)
                else:
                    values = unpacker.unpack(raw[HEADER_V2:HEADER_V2 + n] + bytes(size - n))
                return new(light, values + (raw,))
        return mav.decode(bytearray(raw))

    return decode
