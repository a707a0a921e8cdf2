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
        # the client gone means the gateway has read to the end of the stream: a busy machine can
        # leave it unscheduled for longer than any quiet interval, so do not judge by quiet alone;
        # nor by "not connected" alone: a gateway thread starved until now has not accepted yet
        end = time.monotonic() + timeout
        while (st := gw.snapshot().link) is None or not st.packets_received or st.connected:
            assert time.monotonic() < end, "the gateway never read the end of the stream"
            time.sleep(0.05)
        gw.wait_idle(0.3)
        snap = gw.snapshot()
    finally:
        sim.kill()
        gw.stop()
    assert sim.returncode == 0, sim.stderr.read().decode()
    return snap
