"""Hostile and faulty links, round 2: loss accounting against pymavlink's own mavloss.py, the
source policy under the two bias injections (a second system repeating radials +3 degrees, a
second system sending rotated position and yaw), tcpin with a silent client, liveness and the
one-line errors. Real files, real sockets, real processes."""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from vorcal_link import cli, dialect, link, logs

MOD = dialect.load()
ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args: str, timeout: float = 120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vorcal_link.cli", *args], capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL, cwd=kw.pop("cwd", ROOT), **kw)


@pytest.fixture(scope="module")
def sortie_tlog(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sortie") / "sortie.tlog"
    assert cli.main(["sim", "--out", str(p), "--rate", "max", "--set", "orbit.circuits=0.3"]) == 0
    return p


# ---------------------------------------------------------------------------------------------
# loss accounting == mavloss.py
# ---------------------------------------------------------------------------------------------

COMMON_TYPES = ("HEARTBEAT", "SYSTEM_TIME", "ATTITUDE", "GLOBAL_POSITION_INT", "ALTITUDE")


def _common_frames(tlog: Path) -> list[tuple[float, object]]:
    """The sortie's messages that pymavlink's common dialect knows, as (time, message)."""
    dec = MOD.MAVLink(None)
    out = []
    for rec in logs.open_log(tlog):
        m = dec.decode(bytearray(rec.raw))
        if m.get_type() in COMMON_TYPES:
            out.append((rec.t_unix_s, m))
    return out


def _lossy_tlog(msgs, path: Path, drop: set[int]) -> int:
    """Pack every message with consecutive sequence numbers (as the sender would), write only
    those whose index is not in ``drop``. Returns the number written."""
    mav = MOD.MAVLink(None, srcSystem=1, srcComponent=1)
    n = 0
    with logs.TlogWriter(path) as w:
        for i, (t, m) in enumerate(msgs):
            frame = bytes(m.pack(mav))
            mav.seq = (mav.seq + 1) % 256
            if i not in drop:
                w.write(frame, t)
                n += 1
    return n


def _mavloss(path: Path) -> tuple[int, int]:
    tool = shutil.which("mavloss.py") or str(Path(sys.executable).parent / "mavloss.py")
    if not Path(tool).exists():
        pytest.skip("pymavlink's mavloss.py is not installed")
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK_DIALECT"} | {"MAVLINK20": "1"}
    r = subprocess.run([sys.executable, tool, "--dialect", "common", str(path)], capture_output=True, text=True,
                       env=env, timeout=120)
    m = re.search(r"Total: (\d+) packets, (\d+) lost", r.stdout)
    assert m, r.stdout + r.stderr
    return int(m.group(1)), int(m.group(2))


def _ours(path: Path) -> tuple[int, int]:
    rx = link.MavlinkReceiver(link.open_mavlink(str(path)))
    while not rx.eof:
        rx.poll(0.0)
    st = rx.stats()
    rx.close()
    return st.packets_received, st.packets_lost


@pytest.mark.parametrize("pattern", ["random20", "bursts"])
def test_loss_agrees_with_mavloss_on_lossy_and_bursty_links(sortie_tlog, tmp_path, pattern):
    msgs = _common_frames(sortie_tlog)
    rnd = random.Random(11)
    if pattern == "random20":
        drop = {i for i in range(1, len(msgs)) if rnd.random() < 0.2}
    else:  # bursts of 128..255 (the old counter took them for late packets) and a few short ones
        drop = set()
        for start in range(500, len(msgs) - 400, 1500):
            n = rnd.choice([128, 129, 200, 254, 255, rnd.randint(1, 10)])
            drop.update(range(start, start + n))
    path = tmp_path / f"{pattern}.tlog"
    written = _lossy_tlog(msgs, path, drop)
    packets, lost = _mavloss(path)
    assert packets == written and lost == len(drop)  # the tool itself counts what was dropped
    assert _ours(path) == (packets, lost)
