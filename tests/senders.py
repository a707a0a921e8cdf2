"""MAVLink senders the log and framing tests build their streams with."""

from __future__ import annotations

from typing import Any

TEST_KEY = bytes(range(32))


def signed_sender(mod: Any, sysid: int, compid: int = 1, link_id: int = 1) -> Any:
    """A MAVLink 2 encoder of dialect module ``mod`` that signs every frame with TEST_KEY,
    its signing timestamp starting at 1."""
    mav = mod.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key = TEST_KEY
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = 1
    return mav
