"""Run the reliability experiments and print the table of docs/RELIABILITY.md.

Each row is what was tried, how much of it, what happened, and the command that reproduces
that row alone. Everything is real: simulator processes over loopback UDP and TCP, the gateway
in this process (the same code ``vorcal live`` runs), real files cut and corrupted, and real
``vorcal live`` recorders killed.

    python scripts/reliability_table.py                # everything, about 10 minutes
    python scripts/reliability_table.py --only files   # one group: fuzz, signing, link, sensors, files, crash
    python scripts/reliability_table.py --out table.md

A row whose run ended in an exception says so in its result; the script never stops early.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim.station import station_error_deg  # noqa: E402
from vorcal_link import config, dialect, link, logs  # noqa: E402
from vorcal_link.gateway import Gateway  # noqa: E402
from vorcal_link.pipeline import PIPELINE_HANDLERS  # noqa: E402

MOD = dialect.load()
CIRCUITS = 1.1
SORTIE = ["--set", f"orbit.circuits={CIRCUITS}"]
PIPELINE_IDS = {mid for mid, c in MOD.mavlink_map.items() if c.msgname in PIPELINE_HANDLERS}
Row = dict[str, str]


# ---------------------------------------------------------------------------------------------
# plumbing
# ---------------------------------------------------------------------------------------------


def scenario(**overrides: Any) -> config.Scenario:
    return config.load(overrides={"orbit.circuits": CIRCUITS, **overrides})


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "vorcal_link.cli", *args]


def sim(url: str, *extra: str, rate: str = "100", sortie: list[str] = SORTIE) -> subprocess.Popen:
    return subprocess.Popen(cli("sim", "--out", url, "--rate", rate, *sortie, *extra),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)


def sim_tlog(path: Path, *sets: str, sortie: list[str] = SORTIE, extra: tuple[str, ...] = ()) -> None:
    args = [a for kv in sets for a in ("--set", kv)]
    r = subprocess.run(cli("sim", "--out", str(path), "--rate", "max", *sortie, *args, *extra), capture_output=True,
                       text=True, cwd=ROOT)
    if r.returncode:
        raise RuntimeError(r.stderr.strip().splitlines()[-1])


def live_gateway(url: str, s: config.Scenario | None = None, **kw: Any) -> Gateway:
    s = s or scenario()
    gw = Gateway(s, url, truth_profile=lambda b: station_error_deg(b, s), **kw)
    gw.start()
    return gw


def file_gateway(path: Path, s: config.Scenario | None = None, **kw: Any) -> tuple[Gateway, list[dict]]:
    s = s or scenario()
    events: list[dict] = []
    gw = Gateway(s, str(path), truth_profile=lambda b: station_error_deg(b, s), on_event=events.append, **kw)
    gw.run()
    return gw, events


def drain(gw: Gateway, proc: subprocess.Popen, timeout: float = 180) -> None:
    proc.wait(timeout=timeout)
    gw.wait_idle()


def wait_for(cond: Callable[[], bool], timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError("timed out")
        time.sleep(0.05)


def within_3_sigma(gw: Gateway, name: str = "20") -> tuple[float, int]:
    res = gw.pipeline.tracks[name].truth_residual.table()
    ok = res["count"] > 0
    return (float(np.mean(np.abs(res["error_deg"][ok]) <= 3 * res["sigma_deg"][ok])) if ok.any() else 0.0,
            int(ok.sum()))


def accuracy(gw: Gateway) -> str:
    frac, filled = within_3_sigma(gw)
    return f"{filled}/36 bins, {frac:.0%} within 3σ of the true station error"


def rejects_text(d: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(d.items())) or "none"


def row(group: str, tried: str, size: str, result: str, command: str) -> Row:
    return {"group": group, "tried": tried, "size": size, "result": result, "command": command}


def _fuzz():
    import importlib.util

    spec = importlib.util.spec_from_file_location("vorcal_bench_fuzz", ROOT / "bench" / "fuzz.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------------------------------------
# experiments
# ---------------------------------------------------------------------------------------------


def exp_fuzz(cases: int) -> list[Row]:
    r = _fuzz().heavy(cases, seed=1, log=lambda *_: None)
    kinds: dict[str, int] = {}
    for f in r["failures"]:
        last = [ln for ln in f.strip().splitlines() if ln.strip()][-1].strip()
        kinds[last[:90]] = kinds.get(last[:90], 0) + 1
    fails = "; ".join(f"{n}× {k}" for k, n in kinds.items()) or "none"
    return [row("fuzz", "structure-aware mutations of a sortie's packets through decode → validation → pipeline "
                f"({', '.join(sorted(r['by_op']))})",
                f"{r['cases']} mutations in {r['sorties']} sorties ({r['signed_sorties']} signed) of "
                f"{r['packets_per_sortie']} packets",
                f"rejected: {rejects_text(r['rejects'])}; failures (sorties): {fails}",
                f"python bench/fuzz.py --cases {cases}")]


def exp_signing() -> list[Row]:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        phrase = "correct-horse-battery-staple"
        (d / "key").write_text(phrase + "\n")
        key = hashlib.sha256(phrase.encode()).digest()
        port = free_port()
        gw = live_gateway(f"udpin:127.0.0.1:{port}", signing=link.SigningConfig(key), record=d / "s.mcap",
                          tlog=d / "s.tlog")
        p = sim(f"udpout:127.0.0.1:{port}", "--signing-key", str(d / "key"))
        bad = [link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=99),
               link.open_mavlink(f"udpout:127.0.0.1:{port}", source_system=98,
                                 signing=link.SigningConfig(bytes(range(32))))]
        n = 200
        try:
            wait_for(lambda: gw.snapshot().messages > 2000)
            for k in range(n):
                for tx in bad:
                    link.send(tx, tx.mav.vorcal_laser_range_encode(1_300_000_000 + k * 1000 + 7, 10_050.0, 0.9, 1))
                time.sleep(0.005)
            drain(gw, p)
            frames = [r.raw for r in logs.open_log(d / "s.tlog")][-2000::10]
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
                for f in frames:
                    raw.sendto(f, ("127.0.0.1", port))
            time.sleep(1.0)
            snap = gw.snapshot()
        finally:
            for tx in bad:
                tx.close()
            gw.stop()
        lasers = sum(1 for r in logs.open_log(d / "s.tlog") if r.msgid == MOD.MAVLINK_MSG_ID_VORCAL_LASER_RANGE)
        blob = b"".join(f.read_bytes() for f in d.iterdir() if f.name != "key") + json.dumps(
            [o for _, _, o in logs.iter_mcap_json(d / "s.mcap")]).encode()
        leaks = [k for k in (key, key.hex().encode(), phrase.encode()) if k in blob]
        updates = gw.pipeline.tracks["20"].filt.stats.updates
        return [row("signing", "signed sim → gateway with the key; unsigned and wrong-key senders on the same "
                    "port; genuine packets replayed",
                    f"{n} unsigned, {n} forged, {len(frames)} replayed",
                    f"rejected: {rejects_text(snap.link.rejects)}; filter updates {updates} = signed laser shots "
                    f"{lasers}; {accuracy(gw)}; key found in recordings: {len(leaks)}",
                    "pytest tests/test_reliability.py -k signed")]


def exp_link(loss_levels: list[float]) -> list[Row]:
    out = []
    with tempfile.TemporaryDirectory() as d:
        clean_path = Path(d) / "clean.tlog"
        sim_tlog(clean_path)
        clean, _ = file_gateway(clean_path)
        clean_sig = clean.pipeline.profile_tables()["20"]["sigma_deg"]
    for loss in loss_levels:
        spec = f"loss={loss:g},dup=0.01,reorder=0.05,delay=0.05:0.02"
        port = free_port()
        gw = live_gateway(f"udpin:127.0.0.1:{port}")
        try:
            drain(gw, sim(f"udpout:127.0.0.1:{port}", "--faults", spec))
            snap = gw.snapshot()
        finally:
            gw.stop()
        ratio = gw.pipeline.profile_tables()["20"]["sigma_deg"] / clean_sig
        status = f"gateway stopped: {snap.error}; " if snap.error else ""
        out.append(row("link", f"`--faults {spec}` over UDP", "1 sortie, 1.1 circuits",
                       f"{status}loss reported {snap.link.loss_by_source.get((1, 1), 0):.1%}; "
                       f"rejected: {rejects_text(snap.link.rejects)}; sender restarts detected "
                       f"{snap.link.sender_restarts}; {accuracy(gw)}; bin σ / perfect link: "
                       f"min {np.nanmin(ratio[4:]):.3f} over bins flown once, mean {np.nanmean(ratio):.3f}",
                       "vorcal live --connect udpin:127.0.0.1:P` with `vorcal sim --out udpout:127.0.0.1:P "
                       f"--rate 100 --set orbit.circuits=1.1 --faults {spec}"))
    for kind in ("tcp", "udp"):
        out.append(_restart(kind))
    return out


def _restart(kind: str) -> Row:
    port = free_port(socket.SOCK_STREAM if kind == "tcp" else socket.SOCK_DGRAM)
    sim_url, gw_url = ((f"tcpin:127.0.0.1:{port}", f"tcp:127.0.0.1:{port}") if kind == "tcp"
                       else (f"udpout:127.0.0.1:{port}", f"udpin:127.0.0.1:{port}"))
    short = ["--set", "orbit.circuits=0.4"]
    p = sim(sim_url, sortie=short)
    if kind == "tcp":
        wait_for(lambda: _listening(port))
    gw = live_gateway(gw_url)
    try:
        wait_for(lambda: gw.snapshot().messages > 8000)
        p.kill()
        p.wait()
        time.sleep(1.5)
        before = gw.snapshot()
        p = sim(sim_url, sortie=short)
        drain(gw, p)
        after = gw.snapshot()
    finally:
        p.kill()
        gw.stop()
    status = f"gateway stopped: {after.error}; " if after.error else "gateway kept going; "
    return row("link", f"sim as {'tcpin server, gateway as tcp client' if kind == 'tcp' else 'udpout, gateway udpin'};"
               " sim killed mid-sortie and restarted", "1 kill + restart",
               f"{status}reconnects {after.link.reconnects}; accepted {before.link.accepted} before the kill, "
               f"{after.link.accepted - before.link.accepted} after; sender restarts detected "
               f"{after.link.sender_restarts}",
               f"pytest tests/test_reliability.py -k 'reconnects and {kind}'")


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
        return True
    except OSError:
        return False


def exp_sensors(fractions: list[float], seeds: tuple[int, ...] = (1, 2, 3, 4, 5)) -> list[Row]:
    out = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        for frac in fractions:
            for gate in (True, False):
                tot = {"shots": 0, "outliers": 0, "hit": 0, "false": 0}
                worst = 1.0
                for seed in seeds:
                    path = d / f"o{frac}-{seed}.tlog"
                    if gate:
                        sim_tlog(path, f"faults.outlier_fraction={frac}", "faults.outlier_short_m=300",
                                 extra=("--seed", str(seed)))
                    lasers = [MOD.MAVLink(None).decode(bytearray(r.raw)) for r in logs.open_log(path)
                              if r.msgid == MOD.MAVLINK_MSG_ID_VORCAL_LASER_RANGE]
                    outl = {round(m.time_usec / 1e6, 3) for m in lasers if abs(m.strength - 0.3) < 1e-6}
                    s = scenario() if gate else scenario(**{"filter.gate_probability": 0.0})
                    gw, ev = file_gateway(path, s)
                    warned = {round(e["t"], 3) for e in ev if e["type"] == "notice"
                              and e["text"].startswith("20-state filter gated an outlier (range)")}
                    tot["shots"] += len(lasers)
                    tot["outliers"] += len(outl)
                    tot["hit"] += len(warned & outl)
                    tot["false"] += len(warned - outl)
                    worst = min(worst, within_3_sigma(gw)[0])
                out.append(row("sensors", f"laser outliers 300 m short, fraction {frac:g}"
                               + ("" if gate else ", innovation gate OFF (for comparison)"),
                               f"{len(seeds)} sorties, {tot['shots']} shots, {tot['outliers']} outliers",
                               f"outliers gated (and warned) {tot['hit']}/{tot['outliers']}, good shots gated "
                               f"{tot['false']}; worst sortie: {worst:.0%} of bins within 3σ of the true error",
                               f"vorcal sim --out x.tlog --rate max --set orbit.circuits=1.1 --seed 1 --set "
                               f"faults.outlier_fraction={frac:g} --set faults.outlier_short_m=300"
                               + ("" if gate else "; process with --set filter.gate_probability=0")))
        path = d / "outage.tlog"
        sim_tlog(path, "faults.outage_from_deg=90", "faults.outage_to_deg=180", "faults.outage_circuit=0")
        gw, ev = file_gateway(path)
        pts = [e for e in ev if e["type"] == "profile_point" and e["filter"] == "20"]
        back = [e["t"] for e in ev if e["type"] == "notice" and "back after an outage" in e["text"]]
        sig = np.array([p["sigma_deg"] for p in pts])
        b = np.array([p["bearing_deg"] for p in pts])
        t = np.array([p["t"] for p in pts])
        pre, dur = sig[(b > 70) & (b < 88) & (t < back[0])], sig[(b > 120) & (b < 178) & (t < back[0])]
        post = sig[t > back[0] + 60]
        out.append(row("sensors", "no laser return over 90°–180° of the first circuit (outage)", "1 sortie",
                       f"σ of a profile point {pre.mean():.3f}° before, up to {dur.max():.3f}° in the outage, "
                       f"at most {post.max():.3f}° a minute after; {accuracy(gw)}",
                       "vorcal sim --out x.tlog --rate max --set orbit.circuits=1.1 --set faults.outage_from_deg=90 "
                       "--set faults.outage_to_deg=180 --set faults.outage_circuit=0"))
        path = d / "clean.tlog"
        sim_tlog(path)
        for sigma in (0.5, 1.0, 2.0):
            gw, ev = file_gateway(path, scenario(**{"sensors.range_sigma_m": sigma}))
            names = list(gw.pipeline.tracks)
            status = {n: [e for e in ev if e["type"] == "filter_status" and e["filter"] == n] for n in names}
            div = "/".join(f"{sum(e['diverged'] for e in status[n])}" for n in names)
            nis = "/".join(f"{max(e['nis'] for e in status[n] if e['nis'] == e['nis']):.2f}" for n in names)
            tables = gw.pipeline.profile_tables()
            bad = "/".join(str(int((tables[n]["validity"] == "inconsistent").sum())) for n in names)
            errs = sum(1 for e in ev if e["type"] == "notice" and e["level"] == "error")
            out.append(row("sensors", f"filter told range σ = {sigma:g} m, the sim's is 5 m (divergence check)",
                           "1 sortie", f"{'/'.join(names)}-state: statuses diverged {div} of {len(status[names[0]])}, "
                           f"largest joint NIS/dof {nis}, bins left out as inconsistent {bad}, error notices {errs}",
                           f"vorcal process x.tlog --set sensors.range_sigma_m={sigma:g}"))
    return out


def exp_files(n_cuts: int) -> list[Row]:
    rng = random.Random(5)
    out = []
    short = ["--set", "orbit.circuits=0.3"]
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        sim_tlog(d / "s.tlog", sortie=short)
        data = (d / "s.tlog").read_bytes()
        recs = list(logs.iter_tlog(d / "s.tlog"))
        results = {"cut": [0, 0, 0], "flip": [0, 0, 0]}  # clear errors, exact salvages, cases
        for kind in ("cut", "flip"):
            for _ in range(n_cuts):
                k = rng.randrange(10, len(recs) - 10)
                while kind == "flip" and recs[k].msgid not in PIPELINE_IDS:  # the rest is framed, never read
                    k += 1
                if kind == "cut":
                    pos = recs[k].offset + rng.randrange(1, len(recs[k].raw) + 8)
                    blob, expect = data[:pos], sum(1 for r in recs[:k] if r.msgid in PIPELINE_IDS)
                else:
                    blob = bytearray(data)
                    blob[recs[k].offset + 8 + 10 + rng.randrange(len(recs[k].raw) - 12)] ^= 1 << rng.randrange(8)
                    blob = bytes(blob)
                    expect = sum(1 for r in recs if r.msgid in PIPELINE_IDS) - (recs[k].msgid in PIPELINE_IDS)
                p = d / "x.tlog"
                p.write_bytes(blob)
                results[kind][2] += 1
                results[kind][0] += _clear_error(p, recs[k].offset)
                gw, _ = file_gateway(p, salvage=True)
                results[kind][1] += gw.pipeline.message_count == expect
        for kind, (clear, exact, n) in results.items():
            what = ("cut at a random byte" if kind == "cut"
                    else "one random bit flipped in the payload of a random record the pipeline reads")
            out.append(row("files", f"tlog {what}", f"{n} files",
                           f"one-line error naming the damaged record's offset: {clear}/{n}; salvage recovered "
                           f"exactly every complete undamaged record: {exact}/{n}",
                           "vorcal process x.tlog; vorcal process --salvage x.tlog"))
        dec = MOD.MAVLink(None)
        with logs.McapRecorder(d / "s.mcap") as rec:
            for i, r in enumerate(recs):
                rec.write_mavlink(dec.decode(bytearray(r.raw)), r.t_unix_s)
                if i % 1000 == 999:
                    rec.flush()
        mdata = (d / "s.mcap").read_bytes()
        clear = exact = 0
        for _ in range(n_cuts):
            pos = rng.randrange(200, len(mdata))
            p = d / "x.mcap"
            p.write_bytes(mdata[:pos])
            clear += _clear_error(p, None)
            gw, _ = file_gateway(p, salvage=True)
            exact += gw.pipeline.message_count == _mcap_complete(mdata[:pos])
        out.append(row("files", "MCAP cut at a random byte", f"{n_cuts} files",
                       f"one-line error with an offset: {clear}/{n_cuts}; salvage recovered every message of "
                       f"every complete chunk: {exact}/{n_cuts}",
                       "vorcal process x.mcap; vorcal process --salvage x.mcap"))
    return out


def _clear_error(path: Path, offset: int | None) -> bool:
    try:
        file_gateway(path)
    except logs.LogError as exc:
        msg = str(exc)
        return "\n" not in msg and "offset" in msg and (offset is None or f"offset {offset}" in msg)
    return False


def _mcap_complete(data: bytes) -> int:
    import io

    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    n, wanted = 0, {}
    try:
        for rec in StreamReader(io.BytesIO(data), emit_chunks=True).records:
            if isinstance(rec, Chunk):
                for r in breakup_chunk(rec):
                    if isinstance(r, Message):
                        n += wanted.get(r.channel_id, False)
                    elif hasattr(r, "topic"):
                        wanted[r.id] = r.topic.removeprefix("/mavlink/") in PIPELINE_HANDLERS
    except Exception:
        pass
    return n


def exp_crash(repeats: int) -> list[Row]:
    short = ["--set", "orbit.circuits=0.3"]
    lost = {"kill": [], "int": []}
    readable = {"kill": 0, "int": 0}
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as d:
            d = Path(d)
            procs, sims = {}, []
            for name in ("int", "kill"):
                port = free_port()
                procs[name] = subprocess.Popen(
                    cli("live", "--connect", f"udpin:127.0.0.1:{port}", "--record", str(d / f"{name}.mcap"),
                        "--tlog", str(d / f"{name}.tlog"), "--status-every", "0", *short),
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
                sims.append((port,))
            time.sleep(2.0)
            sims = [sim(f"udpout:127.0.0.1:{port}", rate="25", sortie=short) for (port,) in sims]
            wait_for(lambda d=d, names=tuple(procs): all(
                (d / f"{n}.tlog").exists() and (d / f"{n}.tlog").stat().st_size > 200_000 for n in names))
            time.sleep(random.uniform(0.2, 1.5))
            t_kill = time.time()
            procs["kill"].send_signal(signal.SIGKILL)
            procs["int"].send_signal(signal.SIGINT)
            for p in procs.values():
                p.wait(30)
            for p in sims:
                p.kill()
                p.wait()
            for name in ("kill", "int"):
                salvage = name == "kill"
                tl = list(logs.iter_tlog(d / f"{name}.tlog", salvage=salvage))
                mc = list(logs.iter_mcap_mavlink(d / f"{name}.mcap", salvage=salvage))
                lost[name].append(max(t_kill - tl[-1].t_unix_s, t_kill - mc[-1].t_unix_s))
                r = subprocess.run(cli("process", str(d / f"{name}.mcap"), "--out", str(d / "r"), "--json", *short,
                                       *(["--salvage"] if salvage else [])), capture_output=True, cwd=ROOT)
                readable[name] += r.returncode == 0
    return [
        row("crash", "`vorcal live --record X.mcap --tlog X.tlog` fed by `vorcal sim`, SIGKILL", f"{repeats} kills",
            f"last record at most {max(lost['kill']):.2f} s before the kill (tlog and MCAP); `process --salvage` "
            f"read the MCAP {readable['kill']}/{repeats}", "pytest tests/test_reliability.py -k sigkill"),
        row("crash", "the same, SIGINT", f"{repeats} interrupts",
            f"clean close (MCAP summary, tlog readable without salvage); last record between "
            f"{-max(lost['int']):+.2f} and {-min(lost['int']):+.2f} s from the signal; `process` (no salvage) "
            f"read it {readable['int']}/{repeats}",
            "pytest tests/test_reliability.py -k sigint"),
    ]


# ---------------------------------------------------------------------------------------------

GROUPS = {
    "fuzz": lambda a: exp_fuzz(a.cases),
    "signing": lambda a: exp_signing(),
    "link": lambda a: exp_link([0.0, 0.1, 0.2, 0.3]),
    "sensors": lambda a: exp_sensors([0.1, 0.2, 0.3]),
    "files": lambda a: exp_files(a.cuts),
    "crash": lambda a: exp_crash(a.kills),
}


def markdown(rows: list[Row]) -> str:
    lines = ["| group | what was tried | how much | result | reproduce |", "|---|---|---|---|---|"]
    for r in rows:
        cells = [r[k].replace("|", "\\|") for k in ("group", "tried", "size", "result")]
        lines.append("| " + " | ".join(cells) + f" | `{r['command']}` |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", action="append", choices=sorted(GROUPS), help="run only these groups")
    ap.add_argument("--cases", type=int, default=100_000, help="fuzz mutations (default 100000)")
    ap.add_argument("--cuts", type=int, default=20, help="damaged files per kind (default 20)")
    ap.add_argument("--kills", type=int, default=3, help="recorder kills (default 3)")
    ap.add_argument("--out", type=Path, help="also write the table to this Markdown file")
    args = ap.parse_args(argv)
    rows: list[Row] = []
    for name in args.only or GROUPS:
        t0 = time.monotonic()
        try:
            rows += GROUPS[name](args)
        except Exception as exc:  # a broken experiment is a row too
            rows.append(row(name, "(experiment)", "-", f"FAILED: {type(exc).__name__}: {exc}",
                            f"python scripts/reliability_table.py --only {name}"))
            traceback.print_exc()
        print(f"{name}: {time.monotonic() - t0:.0f} s", file=sys.stderr)
    table = markdown(rows)
    print(table)
    if args.out:
        args.out.write_text(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
