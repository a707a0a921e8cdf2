"""`vorcal dialect install` tried with the real stock tools: mavlogdump, mavloss and MAVProxy,
each run as its own script in a child process, exactly as a user types it.

The install writes into pymavlink's package folder. So that a test run never changes the
environment it runs in, the children import a copy of pymavlink made of symbolic links (its
dialect folders real directories), placed first on their path; the install lands there.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vorcal_link import cli, dialect
from vorcal_link.dialect import install as inst

ROOT = Path(__file__).resolve().parents[1]
SORTIE_S = 150


def script(name: str) -> str:
    found = shutil.which(name) or str(Path(sys.executable).parent / name)
    if not Path(found).exists():
        pytest.skip(f"{name} is not installed")
    return found


def shadow_pymavlink(dest: Path) -> Path:
    """A pymavlink whose files are links to the installed one, but whose dialect folders are ours
    to write into. Returns the folder to put first on PYTHONPATH."""
    import pymavlink

    real = Path(pymavlink.__file__).resolve().parent
    top = dest / "pymavlink"
    top.mkdir(parents=True)
    for entry in real.iterdir():
        if entry.name != "dialects":
            (top / entry.name).symlink_to(entry)
    (top / "dialects").mkdir()
    for entry in (real / "dialects").iterdir():
        if entry.name in ("v10", "v20"):
            (top / "dialects" / entry.name).mkdir()
            for f in entry.iterdir():
                (top / "dialects" / entry.name / f.name).symlink_to(f)
        else:
            (top / "dialects" / entry.name).symlink_to(entry)
    return dest


@pytest.fixture(scope="module")
def tools(tmp_path_factory: pytest.TempPathFactory) -> dict:
    d = tmp_path_factory.mktemp("stock")
    tlog = d / "sortie.tlog"
    assert cli.main(["sim", "--out", str(tlog), "--rate", "max", "--duration", str(SORTIE_S)]) == 0
    shadow = shadow_pymavlink(d / "shadow")
    env = {k: v for k, v in os.environ.items() if k not in ("MAVLINK20", "MAVLINK_DIALECT")}
    # PYTHONDONTWRITEBYTECODE: the linked __pycache__ folders are the real ones; write nothing there
    env.update(PYTHONPATH=os.pathsep.join([str(shadow), str(ROOT)]), PYTHONDONTWRITEBYTECODE="1")
    return {"dir": d, "tlog": tlog, "env": env, "dialects": shadow / "pymavlink" / "dialects"}


def run(argv: list[str], env: dict, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *argv], capture_output=True, text=True, env=env, timeout=timeout,
                          stdin=subprocess.DEVNULL)


def mavloss_total(out: str) -> tuple[int, int]:
    """(packets, lost) from mavloss's closing 'Total: N packets, M lost' line."""
    m = re.search(r"Total: (\d+) packets, (\d+) lost", out)
    assert m, out
    return int(m.group(1)), int(m.group(2))


def test_install_makes_the_dialect_visible_to_mavlogdump_mavloss_and_mavproxy(tools: dict) -> None:
    env, tlog, dialects = tools["env"], tools["tlog"], tools["dialects"]
    mavlogdump, mavloss = script("mavlogdump.py"), script("mavloss.py")
    dump = [mavlogdump, "--dialect", "vorcal", "--format", "json", "--types",
            "VORCAL_LASER_RANGE,VORCAL_VOR_RADIAL", str(tlog)]

    # before: the stock tools cannot find the dialect, and mavloss reports a phantom loss
    assert run(dump, env).returncode != 0
    packets, lost = mavloss_total(run([mavloss, "--dialect", "common", str(tlog)], env).stdout)
    assert lost > 0.02 * packets, "our messages read as unknown should break mavloss's sequence count"

    r = run(["-m", "vorcal_link.cli", "dialect", "install", "--json"], env)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert Path(doc["pymavlink_dialects"]) == dialects.resolve()
    ours = {f"v20/{p.name}" for p in dialect.XML_PATH.parent.glob("*.xml")}  # vorcal.xml and what it includes
    assert {Path(f["path"]).relative_to(dialects.resolve()).as_posix() for f in doc["files"]} == {
        "v20/vorcal.py", "v10/vorcal.py", *ours}
    assert (dialects / "v20" / "vorcal.py").read_text() == inst.MODULE_PATH.read_text()
    assert not (inst.pymavlink_dialects() / "v20" / "vorcal.py").exists() or \
        inst.pymavlink_dialects() == dialects.resolve(), "the test must not install into the real pymavlink"

    # mavlogdump: our messages decoded, values as the simulator sent them
    r = run(dump, env)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    kinds = {row["meta"]["type"] for row in rows}
    assert kinds == {"VORCAL_LASER_RANGE", "VORCAL_VOR_RADIAL"}
    lasers = [row["data"]["range_m"] for row in rows if row["meta"]["type"] == "VORCAL_LASER_RANGE"]
    assert len(lasers) >= SORTIE_S // 30 and all(9_000 < x < 11_500 for x in lasers)

    # mavloss, started without MAVLINK20 (the v10 alias): every packet counted, no phantom loss
    assert "MAVLINK20" not in env
    packets2, lost2 = mavloss_total(run([mavloss, "--dialect", "vorcal", str(tlog)], env).stdout)
    assert lost2 == 0 and packets2 > packets


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavproxy_headless_with_our_dialect_forwards_our_messages(tools: dict, tmp_path: Path) -> None:
    mavproxy = script("mavproxy.py")
    env = tools["env"]
    assert run(["-m", "vorcal_link.cli", "dialect", "install"], env).returncode == 0
    dialect.load()
    from pymavlink import mavutil

    p_in, p_out = free_udp_port(), free_udp_port()
    rx = mavutil.mavlink_connection(f"udpin:127.0.0.1:{p_out}", dialect="vorcal")
    proxy = subprocess.Popen([sys.executable, mavproxy, "--dialect=vorcal", f"--master=udpin:127.0.0.1:{p_in}",
                              f"--out=udpout:127.0.0.1:{p_out}", "--daemon", "--nowait", "--default-modules=",
                              f"--state-basedir={tmp_path}"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL,
                             env=env, cwd=tmp_path)
    seen: dict[str, int] = {}
    try:
        deadline = time.monotonic() + 180
        # fly again until a whole laser shot got through: MAVProxy may start listening mid-sortie
        while proxy.poll() is None and "VORCAL_LASER_RANGE" not in seen and time.monotonic() < deadline:
            sim = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "sim", "--out",
                                  f"udpout:127.0.0.1:{p_in}", "--rate", "20", "--duration", "70"],
                                 env=env, capture_output=True, timeout=120)
            assert sim.returncode == 0, sim.stderr
            while (m := rx.recv_match(blocking=True, timeout=1.0)) is not None:
                seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
        assert proxy.poll() is None, f"MAVProxy exited: {proxy.stderr.read().decode()[-2000:]}"
    finally:
        proxy.terminate()
        try:
            proxy.wait(10)
        except subprocess.TimeoutExpired:
            proxy.kill()
            proxy.wait(10)
        rx.close()
    assert seen.get("VORCAL_LASER_RANGE", 0) >= 1 and seen.get("VORCAL_VOR_RADIAL", 0) >= 10, seen
    assert seen.get("VORCAL_LOS_ANGLES", 0) >= 1 and seen.get("ATTITUDE", 0) >= 100, seen


def test_install_never_overwrites_a_foreign_file_and_uninstall_removes_only_ours(tmp_path: Path) -> None:
    root = tmp_path / "dialects"
    (root / "v20").mkdir(parents=True)
    (root / "v10").mkdir()
    foreign = root / "v20" / "vorcal.py"
    foreign.write_text("# somebody else's dialect called vorcal\n")
    with pytest.raises(inst.InstallError, match="not written by vorcal"):
        inst.install(root=root)
    assert foreign.read_text().startswith("# somebody else's") and not (root / "v10" / "vorcal.py").exists()
    assert dict((p.name + p.parent.name, s) for p, s in inst.install(force=True, root=root))["vorcal.pyv20"] \
        == "replaced"
    assert all(s == "up to date" for _, s in inst.install(root=root))
    (root / "v10" / "vorcal.py").write_text(inst.MARK + " an older alias\n")
    assert [t.state for t in inst.targets(root)][-1] == "stale"
    assert all(t.state == "current" for t in inst.targets(root)[:-1])
    assert dict((f"{p.parent.name}/{p.name}", s) for p, s in inst.install(root=root))["v10/vorcal.py"] == "updated"
    (root / "v20" / "vorcal.xml").write_text("<mavlink/>\n")  # a foreign XML is left alone
    done = dict((f"{p.parent.name}/{p.name}", s) for p, s in inst.uninstall(root=root))
    assert done.pop("v20/vorcal.xml") == "not ours, left"
    assert set(done.values()) == {"removed"} and {"v20/vorcal.py", "v10/vorcal.py"} <= set(done)
    assert sorted(p.name for p in root.rglob("*") if p.is_file()) == ["vorcal.xml"]


def test_dialect_path_reports_the_state_and_bad_use_is_one_line(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "dialect", "path", "--json"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert Path(doc["xml"]) == dialect.XML_PATH and Path(doc["module"]).is_file()
    assert {f["state"] for f in doc["files"]} <= {"absent", "current", "stale", "foreign"}
    r = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "dialect", "nonsense"], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
