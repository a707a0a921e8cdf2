"""The shipped Foxglove layout refers only to topics and fields that a recording of ours has.

A short sortie goes from the simulator over TCP loopback into the gateway, which records MCAP;
every message path of every panel in ``docs/foxglove/vorcal-layout.json`` must name a channel
of that file, a property of its JSON schema, and a field its messages carry (numbers where a
plot needs numbers).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from vorcal_link import config
from vorcal_link.gateway import Gateway

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / "docs" / "foxglove" / "vorcal-layout.json"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("foxglove") / "sortie.mcap"
    port = free_tcp_port()
    # paced (10 s of wall time), so the once-a-second link records see the client connected
    gw = Gateway(config.load(), f"tcpin:127.0.0.1:{port}", record=path)
    gw.start()
    try:
        sim = subprocess.run([sys.executable, "-m", "vorcal_link.cli", "sim", "--out", f"tcp:127.0.0.1:{port}",
                              "--rate", "20", "--duration", "200"], capture_output=True, text=True, timeout=180)
        assert sim.returncode == 0, sim.stderr
        gw.wait_idle(0.3)
    finally:
        gw.stop()
    return path


def layout_paths(doc: dict) -> list[tuple[str, str, str]]:
    """(panel, kind, message path) for every path the layout's panels read; numbers are reference lines."""
    out = []
    for panel, cfg in doc["configById"].items():
        kind = panel.split("!", 1)[0]
        for p in cfg.get("paths", []):
            if not _is_number(p["value"]):
                out.append((panel, kind, p["value"]))
        if cfg.get("xAxisPath"):
            out.append((panel, kind, cfg["xAxisPath"]["value"]))
        if cfg.get("topicPath"):
            out.append((panel, kind, cfg["topicPath"]))
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def panels_in(node) -> set[str]:
    if isinstance(node, str):
        return {node}
    return panels_in(node["first"]) | panels_in(node["second"])


def test_layout_is_well_formed() -> None:
    doc = json.loads(LAYOUT.read_text())
    assert panels_in(doc["layout"]) == set(doc["configById"])
    kinds = {p.split("!", 1)[0] for p in doc["configById"]}
    assert {"Plot", "StateTransitions", "RawMessages"} <= kinds
    profile = doc["configById"]["Plot!profile"]
    assert profile["xAxisVal"] == "custom" and profile["xAxisPath"]["value"].endswith(".bearing_deg")
    assert {p["value"].rsplit(".", 1)[-1] for p in profile["paths"] if not _is_number(p["value"])} == {
        "error_deg", "low_deg", "high_deg"}


def test_every_topic_and_field_of_the_layout_is_in_our_recording(recording: Path) -> None:
    doc = json.loads(LAYOUT.read_text())
    with open(recording, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        schemas = {c.topic: json.loads(summary.schemas[c.schema_id].data) for c in channels.values()}
        wanted = {path.split(".", 1)[0] for _, _, path in layout_paths(doc)}
        missing = wanted - set(channels)
        assert not missing, f"layout topics not recorded: {sorted(missing)}"
        samples: dict[str, list[dict]] = {t: [] for t in wanted}
        for _, channel, message in reader.iter_messages(topics=sorted(wanted)):
            samples[channel.topic].append(json.loads(message.data))
    for panel, kind, path in layout_paths(doc):
        topic, _, field = path.partition(".")
        assert samples[topic], f"{panel}: no messages on {topic}"
        if not field:
            continue
        assert field in schemas[topic]["properties"], f"{panel}: {field} not in the schema of {topic}"
        values = [m[field] for m in samples[topic] if field in m]
        assert len(values) == len(samples[topic]), f"{panel}: {path} missing from some messages"
        if kind == "Plot":
            numbers = [v for v in values if isinstance(v, int | float) and not isinstance(v, bool)]
            assert numbers, f"{panel}: {path} has no numeric value to plot"
    # the band is the estimate -/+ its sigma, as the dashboard draws it
    for m in samples["/vorcal/profile/20"]:
        assert m["low_deg"] == pytest.approx(m["error_deg"] - m["sigma_deg"])
        assert m["high_deg"] == pytest.approx(m["error_deg"] + m["sigma_deg"])
    link = samples["/vorcal/link"]
    assert len(link) >= 2 and link[-1]["packets_received"] > link[0]["packets_received"]
    assert any(m["connected"] for m in link) and link[-1]["loss_percent"] == pytest.approx(0.0)  # TCP loses nothing
