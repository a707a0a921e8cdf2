"""The asv-soft SDR payload as a VOR source: its record, its heartbeat and its wrapped form.

The payload (asv-soft/asv-mavlink, dialect ``asv_sdr.xml``; our wire-compatible subset is
``dialect/asv_sdr_subset.xml``) identifies itself with a HEARTBEAT of ``type`` 251
(MAV_TYPE_ASV_SDR_PAYLOAD) whose ``custom_mode`` names the record being made: 13137 is VOR.
In that mode it sends ASV_SDR_RECORD_DATA_VOR (13137): the measured azimuth, stamped in UNIX
time, with the payload's own GNSS fix, its filtered position and its attitude.

Wrapped form. Every asv_sdr message description carries ``[!WRAP_TO_V2_EXTENSION_PACKET!]``.
asv-soft's code generator turns that marker into ``WrapToV2Extension = true``, and its
``MavlinkV2WrapFeature``, when a link registers it, sends such a message as a V2_EXTENSION
(248) with ``message_type`` 32535 whose ``payload`` is the complete MAVLink 2 frame of the
inner message (header, payload, CRC), zero-padded; its receiver unwraps the same way. The
library does not register the feature by default, so both forms occur: :func:`unwrap` turns
the wrapped one into the inner message and the rest of vorcal never sees the difference.
"""

from __future__ import annotations

from typing import Any

MAV_TYPE_ASV_SDR_PAYLOAD = 251
CUSTOM_MODE_VOR = 13137  # ASV_SDR_CUSTOM_MODE_VOR == the record's message id
RECORD_VOR = "ASV_SDR_RECORD_DATA_VOR"
WRAPPER = "V2_EXTENSION"
WRAP_MESSAGE_TYPE = 32535  # MavlinkV2WrapFeature.V2ExtensionMessageId
_HEADER, _CRC, _SIGNATURE = 10, 2, 13


def unwrap(msg: Any, mav: Any) -> Any | None:
    """The message inside an asv-soft wrapped V2_EXTENSION, decoded and CRC-checked by ``mav``
    (a pymavlink MAVLink object of our dialect); None if ``msg`` is no such wrapper or its
    content is not a valid frame."""
    if msg.get_type() != WRAPPER or msg.message_type != WRAP_MESSAGE_TYPE:
        return None
    data = bytes(msg.payload)
    if len(data) < _HEADER + _CRC or data[0] != 0xFD:
        return None
    n = _HEADER + data[1] + _CRC + (_SIGNATURE if data[2] & 1 else 0)
    if n > len(data):
        return None
    try:
        inner = mav.decode(bytearray(data[:n]))
    except Exception:  # bad CRC or an id we cannot decode
        return None
    if inner is None or inner.get_type() in ("BAD_DATA", WRAPPER) or inner.get_type().startswith("UNKNOWN_"):
        return None
    return inner


def wrap(inner_frame: bytes, mav: Any, target_system: int = 0, target_component: int = 0) -> Any:
    """The V2_EXTENSION asv-soft sends for ``inner_frame`` (a packed MAVLink 2 frame): for the
    simulator and the tests, the sender's side of :func:`unwrap`."""
    if len(inner_frame) > 249:
        raise ValueError(f"a {len(inner_frame)}-byte frame does not fit V2_EXTENSION's 249-byte payload")
    payload = list(inner_frame) + [0] * (249 - len(inner_frame))
    return mav.v2_extension_encode(0, target_system, target_component, WRAP_MESSAGE_TYPE, payload)


def is_payload_heartbeat(msg: Any) -> bool:
    """A HEARTBEAT from an asv-soft SDR payload (any mode)."""
    return msg.get_type() == "HEARTBEAT" and msg.type == MAV_TYPE_ASV_SDR_PAYLOAD


def mode_name(custom_mode: int) -> str:
    """The payload's record mode, as asv-soft names it."""
    return {0: "IDLE", 13135: "LLZ", 13136: "GP", CUSTOM_MODE_VOR: "VOR"}.get(custom_mode, str(custom_mode))
