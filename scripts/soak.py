"""Soak: does the gateway's memory stay flat over a long sortie, and under a flood?

``sortie`` (default): ``vorcal live`` listens on ``tcpin:`` and ``vorcal sim --rate max`` flies
HOURS simulated hours into it over a real TCP socket (TCP is flow-controlled: nothing is lost
however fast the simulator runs, so the gateway is the bottleneck). The gateway's resident set
(VmRSS of its process, from /proc) is read at each of its status lines, once a wall second, and
kept once every EVERY simulated minutes.

``flood``: the same ``vorcal live``, fed over UDP by this script with valid frames whose stream
keys never repeat (every system and component id, every filter and bin of
VORCAL_PROFILE_POINT), COUNT frames in all; RSS is read every 2 % of them.

Both write a CSV and a PNG and print the RSS slope (MB per simulated hour, or per million
frames), fitted by least squares after the first WARMUP of the run (buffers fill to their caps
first), and a verdict: flat if the slope times the run's length stays under TOLERANCE_MB.

    python scripts/soak.py --hours 6 --out soak              # soak/soak.csv, soak/soak.png
    python scripts/soak.py --mode flood --count 2000000 --out soak
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

CIRCUIT_S = 2 * math.pi * 10_000.0 / 113.2  # the nominal orbit: 10 km at 113.2 m/s
STATUS = re.compile(r"t=\s*([\d.]+)s .*?msgs=(\d+)")
TOLERANCE_MB = 10.0
WARMUP = 1 / 6


def rss_mb(pid: int) -> float | None:
    """Resident set size of a process in MB (VmRSS), None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_live(url: str, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "live", "--connect", url,
                             "--status-every", "1", "--idle-exit", "15", *extra],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)


def wait_listening(port: int, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()  # a silent client: harmless
            return
        except OSError:
            time.sleep(0.1)
    raise SystemExit("soak: the gateway never listened")


def fit(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y on x after the warm-up (units of y per unit of x)."""
    keep = x >= WARMUP * x.max()
    if keep.sum() < 3:
        return float("nan")
    return float(np.polyfit(x[keep], y[keep], 1)[0])


def plot(path: Path, x: np.ndarray, y: np.ndarray, slope: float, xlabel: str, unit: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(x, y, ".-", ms=3)
    keep = x >= WARMUP * x.max()
    if keep.sum() >= 3:
        c = np.polyfit(x[keep], y[keep], 1)
        ax.plot(x[keep], np.polyval(c, x[keep]), "r--", label=f"fit after the warm-up: {slope:+.2f} MB {unit}")
        ax.legend(loc="lower right")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("gateway RSS (MB)")
    ax.set_ylim(0, max(y.max() * 1.15, 1))
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def soak_sortie(hours: float, every_min: float, out: Path) -> int:
    circuits = math.floor(hours * 3600.0 / CIRCUIT_S * 1e4) / 1e4  # rounded down: stay within the limit
    port = free_port(socket.SOCK_STREAM)
    sets = ["--set", f"orbit.circuits={circuits:.4f}"]
    live = start_live(f"tcpin:127.0.0.1:{port}", *sets)
    samples: list[tuple[float, float, int, float]] = []  # (wall s, sortie s, messages, RSS MB)
    wall0 = time.monotonic()

    def read_status() -> None:
        for line in live.stderr:
            m = STATUS.search(line)
            rss = rss_mb(live.pid)
            if m and rss is not None:
                samples.append((time.monotonic() - wall0, float(m.group(1)), int(m.group(2)), rss))
            elif "error" in line.lower():
                print(line.rstrip(), file=sys.stderr)

    reader = threading.Thread(target=read_status, daemon=True)
    reader.start()
    wait_listening(port)
    sim = subprocess.Popen([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", f"tcp:127.0.0.1:{port}",
                            "--rate", "max", *sets], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    last_report = 0.0
    while sim.poll() is None or live.poll() is None:
        time.sleep(1.0)
        if sim.poll() not in (None, 0):
            live.terminate()
            live.wait(30)
            break
        if samples and samples[-1][0] - last_report >= 60:
            w, t, n, r = samples[-1]
            last_report = w
            print(f"soak: wall {w / 60:5.1f} min  sortie {t / 3600:5.2f} h  {n} messages  RSS {r:6.1f} MB",
                  file=sys.stderr)
    reader.join(5)
    if sim.returncode != 0:
        raise SystemExit(f"soak: the simulator failed: {sim.stderr.read().strip()[-300:]}")
    wall = time.monotonic() - wall0
    kept, next_t = [], 0.0
    for smp in samples:  # one sample per EVERY simulated minutes
        if smp[1] >= next_t:
            kept.append(smp)
            next_t = smp[1] + every_min * 60.0
    if samples and kept[-1] is not samples[-1]:
        kept.append(samples[-1])
    arr = np.array(kept, dtype=float)
    with open(out / "soak.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["sortie_min", "wall_s", "messages", "rss_mb"])
        for wall_s, t, n, r in kept:
            w.writerow([f"{t / 60:.1f}", f"{wall_s:.1f}", n, f"{r:.1f}"])
    hours_flown = arr[-1, 1] / 3600.0
    slope = fit(arr[:, 1] / 3600.0, arr[:, 3])
    plot(out / "soak.png", arr[:, 1] / 3600.0, arr[:, 3], slope, "sortie hours (simulated)", "per hour",
         f"vorcal live, {hours_flown:.1f} h sortie at --rate max over TCP ({wall / 60:.0f} min wall)")
    flat = abs(slope) * hours_flown <= TOLERANCE_MB
    print(f"soak: {hours_flown:.2f} simulated h ({int(arr[-1, 2])} messages) in {wall / 60:.1f} min wall "
          f"({hours_flown * 3600 / wall:.0f}x real time); RSS {arr[0, 3]:.1f} MB first, {arr[:, 3].max():.1f} MB max, "
          f"{arr[-1, 3]:.1f} MB last; slope after the first {WARMUP * hours_flown * 60:.0f} min: "
          f"{slope:+.2f} MB/h; verdict: {'FLAT' if flat else 'GROWING'} "
          f"(|slope| x {hours_flown:.1f} h {'<=' if flat else '>'} {TOLERANCE_MB:g} MB)")
    return 0 if flat else 1


def flood_frames(count: int):
    """Valid VORCAL_PROFILE_POINT frames, no two on the same stream key (system, component,
    filter, bin), each time stamped forward so none is a duplicate or out of order."""
    from vorcal_link import dialect

    mod = dialect.load()
    mavs: dict[tuple[int, int], object] = {}
    k = 0
    while k < count:
        for sysid in range(1, 256):
            for comp in range(256):
                mav = mavs.get((sysid, comp))
                if mav is None:
                    mav = mavs[(sysid, comp)] = mod.MAVLink(None, srcSystem=sysid, srcComponent=comp)
                states, bin_ = divmod(k // (255 * 256), 65536)
                msg = mav.vorcal_profile_point_encode(1_000_000 + k, 1 + states % 255, 0.0, 0.1, 0.2, bin_, 1, 0)
                yield bytes(msg.pack(mav))
                mav.seq = (mav.seq + 1) % 256
                k += 1
                if k >= count:
                    return


def flood_tables(count: int) -> dict[str, tuple[int, int]]:
    """The same flood through the receiver's checks in this process: every table's size at the
    end against its cap (validator streams and senders, loss counter, other sources)."""
    from vorcal_link import dialect, loss, source, validate

    parser = dialect.load().MAVLink(None)
    state, policy, seq = validate.ValidatorState(), source.SourcePolicy(), loss.LossCounter()
    for k, frame in enumerate(flood_frames(count)):
        msg = parser.decode(bytearray(frame))
        seq.add((msg.get_srcSystem(), msg.get_srcComponent()), msg.get_seq(), frame)
        validate.screen(msg, state, policy, float(k))
    return {"validator streams": (len(state.streams), state.max_streams),
            "validator senders": (len(state.clocks), state.max_senders),
            "loss counter sources": (len(seq.sources), loss.MAX_SOURCES + 1),
            "other sources": (len(policy.others), source.MAX_SOURCES + 1)}


def soak_flood(count: int, out: Path) -> int:
    port = free_port(socket.SOCK_DGRAM)
    live = start_live(f"udpin:127.0.0.1:{port}")
    taken = threading.Event()

    def drain() -> None:
        for line in live.stderr:
            if "msgs=" in line:
                taken.set()
            elif "error" in line.lower():
                print(line.rstrip(), file=sys.stderr)

    threading.Thread(target=drain, daemon=True).start()
    taken.wait(60)  # its first status line: the port is bound
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    samples = [(0, rss_mb(live.pid) or 0.0)]
    step = max(count // 50, 1)
    wall0 = time.monotonic()
    for i, frame in enumerate(flood_frames(count), 1):
        tx.sendto(frame, ("127.0.0.1", port))
        if i % 200 == 0:
            time.sleep(0.002)  # paced: a UDP burst beyond the socket buffer is simply lost
        if i % step == 0:
            samples.append((i, rss_mb(live.pid) or float("nan")))
    tx.close()
    live.wait(120)
    wall = time.monotonic() - wall0
    arr = np.array(samples, dtype=float)
    with open(out / "flood.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frames_sent", "rss_mb"])
        for n, r in samples:
            w.writerow([n, f"{r:.1f}"])
    slope = fit(arr[:, 0] / 1e6, arr[:, 1])
    plot(out / "flood.png", arr[:, 0] / 1e6, arr[:, 1], slope, "million frames (sent, unique stream keys)",
         "per million frames", f"vorcal live under a flood of {count} valid frames, no stream key twice")
    millions = count / 1e6
    tables = flood_tables(count)
    bounded = all(n <= cap for n, cap in tables.values())
    print("flood: tables after it (size / cap): " + ", ".join(f"{k} {n}/{cap}" for k, (n, cap) in tables.items()))
    flat = abs(slope) * millions <= TOLERANCE_MB and bounded
    print(f"flood: {count} frames in {wall:.0f} s; RSS {arr[0, 1]:.1f} MB before, {arr[:, 1].max():.1f} MB max, "
          f"{arr[-1, 1]:.1f} MB last; slope after the first {WARMUP:.0%}: {slope:+.2f} MB per million frames; "
          f"verdict: {'FLAT' if flat else 'GROWING'}")
    return 0 if flat else 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mode", choices=("sortie", "flood"), default="sortie")
    ap.add_argument("--hours", type=float, default=6.0, help="simulated hours (at most 6; default 6)")
    ap.add_argument("--every", type=float, default=5.0, metavar="MIN", help="simulated minutes between samples")
    ap.add_argument("--count", type=int, default=2_000_000, help="flood: frames to send")
    ap.add_argument("--out", type=Path, default=Path("soak"), help="directory for the CSV and PNG")
    args = ap.parse_args(argv)
    if not 0 < args.hours <= 6:
        ap.error("--hours: more than 0 and at most 6 (the simulator's limit)")
    args.out.mkdir(parents=True, exist_ok=True)
    return soak_sortie(args.hours, args.every, args.out) if args.mode == "sortie" else soak_flood(args.count, args.out)


if __name__ == "__main__":
    sys.exit(main())
