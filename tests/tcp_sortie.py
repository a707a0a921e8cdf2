"""A simulated sortie over TCP loopback into a live gateway: the shape the end-to-end tests share.

TCP is flow-controlled, so ``--rate max`` loses nothing however busy the machine is; the test
then sees exactly the messages the simulator sent.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time

from vorcal_link.gateway import Gateway, Snapshot


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sk:
        sk.bind(("127.0.0.1", 0))
        return sk.getsockname()[1]


def fly_into(gw: Gateway, port: int, *sim_args: str, timeout: float = 300.0) -> Snapshot:
    """Start ``gw`` (listening on ``tcpin:127.0.0.1:port``), fly ``vorcal sim --rate max
    *sim_args`` into it to the end, wait until the gateway has processed everything, stop it
    and return its last snapshot."""
    gw.start()  # the listening socket is open when this returns
    sim = subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", f"tcp:127.0.0.1:{port}",
                            "--rate", "max", *sim_args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        sim.wait(timeout=timeout)
        # Done when the client is gone (the gateway has read to the end of the stream; not before
        # it has received anything: a gateway thread starved until now has not accepted yet) and
        # the pipeline has taken every message the link accepted. A busy machine can leave the
        # gateway unscheduled for longer than any quiet interval, so quiet alone proves nothing.
        end = time.monotonic() + timeout
        while not _drained(snap := gw.snapshot()):
            assert time.monotonic() < end, "the gateway never processed the end of the stream"
            time.sleep(0.05)
    finally:
        sim.kill()
        gw.stop()
    assert sim.returncode == 0, sim.stderr.read().decode()
    return snap


def _drained(snap: Snapshot) -> bool:
    st = snap.link
    return st is not None and st.packets_received > 0 and not st.connected and not snap.backlog
