"""Does the dashboard keep up with the simulator at --rate max?

    python bench/bench_dashboard.py [--circuits 1 2]

Runs what ``vorcal demo --rate max`` runs: the real ``vorcal sim`` subprocess sending over TCP
loopback as fast as it can (TCP's flow control holds it back if the gateway falls behind), the
gateway, and the Textual app (headless, redrawing at its usual 10 Hz). For each sortie length it
reports the simulator's send rate, how much the gateway processed, the packet loss counted from
MAVLink sequence gaps, and the drain time: how long after the simulator's last packet the
gateway had processed everything. If the gateway keeps up, the drain time stays the same however
long the sortie; a growing lag shows as a drain time that grows with the sortie.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from sim.station import station_error_deg  # noqa: E402
from tui.app import VorcalApp  # noqa: E402
from vorcal_link import config  # noqa: E402
from vorcal_link.commands.demo import SimProcess, free_tcp_port  # noqa: E402
from vorcal_link.commands.tui import wait_bound  # noqa: E402
from vorcal_link.gateway import Gateway  # noqa: E402


async def one(circuits: float) -> dict:
    s = config.load(overrides={"orbit.circuits": circuits})
    port = free_tcp_port()
    gw = Gateway(s, f"tcpin:127.0.0.1:{port}", truth_profile=lambda b: station_error_deg(b, s))
    sim = SimProcess([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", f"tcp:127.0.0.1:{port}",
                      "--rate", "max", "--set", f"orbit.circuits={circuits}"])
    app = VorcalApp(gw, source_label="bench", start_gateway=False)
    gw.start()
    wait_bound(gw)
    async with app.run_test(size=(150, 46)):
        t0 = time.monotonic()
        sim.start()
        while sim.proc.poll() is None:
            await asyncio.sleep(0.05)
        t_sent = time.monotonic()
        last, quiet = -1, 0
        while quiet < 4:
            await asyncio.sleep(0.05)
            n = gw.snapshot().messages
            quiet = quiet + 1 if n == last else 0
            last = n
            if quiet == 1:
                t_done = time.monotonic()
        snap = gw.snapshot()
    gw.stop()
    sim.stop()
    last_line = sim.last_line()
    sent = int(last_line.split()[1]) if last_line.startswith("sent ") else None
    return {"circuits": circuits, "sent": sent, "processed": snap.messages, "send_s": t_sent - t0,
            "drain_s": t_done - t_sent, "loss": None if snap.link is None else snap.link.loss_fraction,
            "bins": int((snap.profiles["20"]["count"] > 0).sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--circuits", type=float, nargs="+", default=[1.0, 2.0])
    args = ap.parse_args()
    for c in args.circuits:
        r = asyncio.run(one(c))
        print(f"{c:g} circuit(s): sim sent {r['sent']} msgs in {r['send_s']:.1f} s "
              f"({(r['sent'] or 0) / r['send_s']:.0f} msg/s); gateway processed {r['processed']} "
              f"(ratio {r['processed'] / max(r['sent'] or 1, 1):.3f}), drained {r['drain_s']:.2f} s after the "
              f"last packet; loss {r['loss']:.2%}; bins {r['bins']}/36")


if __name__ == "__main__":
    main()
