"""The fast paths give the same profiles as a plain reference path on the same recorded sortie.

Fast (what `vorcal process` runs): messages in batches of thousands, VOR samples placed several
at a time, the whole steps of a feed discretised in one stacked call, one Phi, Qd per step
shared by the filters with the same process model, every filter's laser shot linearised in one
vectorised call, each step's Phi and Qd rebuilt on the
backward pass from stored kinematics, x and P kept only where an update changed them, our own
RTS. Reference: one message at a time (so every VOR sample is handled on its own, the moment it
can be placed), each filter discretising its own step alone and linearising its own shot, every
record's x, P, Phi and Qd kept exactly as the forward pass composed them, and filterpy's
``rts_smoother``.

Decoding: the log replay's light messages (:mod:`vorcal_link.decode`) against pymavlink's own
decode, message by message and as whole ``vorcal process`` reports, on the sortie and on a
hostile copy of it (CRC-valid mutations of fields, lengths, ids and senders, duplicates, swaps,
damaged frames).
"""

from __future__ import annotations

import importlib.util
import json
import math
import random
import struct
import sys
from collections import Counter, deque
from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import rts_smoother

from vorcal_link import cli, config, dialect, gateway, logs
from vorcal_link.decode import LightMessage, make_decoder
from vorcal_link.estimator import system_matrix_for
from vorcal_link.filters import process_model
from vorcal_link.gateway import Gateway
from vorcal_link.pipeline import Pipeline


def _bench_fuzz():
    """bench/fuzz.py's mutations (test_fuzz.py loads the same module under the same name)."""
    name = "vorcal_bench_fuzz"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).parents[1] / "bench" / "fuzz.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


fuzz = _bench_fuzz()

SORTIE_S = 420  # three laser updates after the first fix: enough for a smoother to move the profile


class CapturedHistory:
    """Keeps what the forward pass computed: x, P and the composed (Phi, Qd) into each record."""

    def __init__(self, filt) -> None:
        self.records: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        n = filt.n
        self._Phi, self._Q = np.eye(n), np.zeros((n, n))
        forward = filt.propagate_with

        def capture(Phi: np.ndarray, Qd: np.ndarray) -> None:
            self._Phi, self._Q = Phi @ self._Phi, Phi @ self._Q @ Phi.T + Qd
            forward(Phi, Qd)

        filt.propagate_with = capture

    def __len__(self) -> int:
        return len(self.records)

    def add_segment(self, *kinematics: float) -> None:
        pass  # the transition is captured as the filter applies it

    def add_break(self) -> None:
        raise AssertionError("the nominal sortie has no gap")

    def add_state(self, t: float, x: np.ndarray, P: np.ndarray, revision=None) -> None:
        self.records.append((t, x.copy(), P.copy(), self._Phi, self._Q))
        self._Phi, self._Q = np.eye(len(x)), np.zeros((len(x), len(x)))

    def smooth(self):
        t = np.array([r[0] for r in self.records])
        xs, Ps = np.array([r[1] for r in self.records]), np.array([r[2] for r in self.records])
        Fs, Qs = np.array([r[3] for r in self.records]), np.array([r[4] for r in self.records])
        # filterpy takes Fs[k] as the step from k to k+1 (ours are into k), and inverts the
        # predicted covariance as it is, so it runs in states scaled to unit prior sigma
        T = 1.0 / np.sqrt(np.diag(Ps[0]))
        sF = np.concatenate([Fs[1:], Fs[:1]]) * T[:, None] / T[None, :]
        sQ = np.concatenate([Qs[1:], Qs[:1]]) * T[:, None] * T[None, :]
        x_s, P_s, _, _ = rts_smoother(xs * T, Ps * T[:, None] * T[None, :], sF, sQ)
        P_s = P_s / T[:, None] / T[None, :]
        return t, x_s / T, P_s[:, :4, :4]


class ReferencePipeline(Pipeline):
    def __init__(self, *args, **kw) -> None:
        super().__init__(*args, **kw)
        for tr in self.tracks.values():
            tr.history = CapturedHistory(tr.filt)

    PREFETCH_STEPS = False  # each step discretised alone, as it comes

    def _discretise(self, A, dt):
        return [process_model(self.s, tr.filt.design, A, dt) for tr in self.tracks.values()]  # each its own

    def _linearised(self, target, lat, lon, alt, frame):
        return [None] * len(self.tracks)  # each filter linearises its own shot, in its update

    def feed_many(self, msgs) -> list[dict]:
        out: list[dict] = []
        for m in msgs:
            out += super().feed_many((m,))
        return out


@pytest.fixture(scope="module")
def sortie(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("fast") / "sortie.tlog"
    assert cli.main(["sim", "--out", str(path), "--rate", "max", "--duration", str(SORTIE_S)]) == 0
    return path


def test_fast_and_reference_paths_give_the_same_profiles(sortie):
    s = config.load()
    fast = Gateway(s, str(sortie), keep_history=True)
    fast.run()
    ref = Gateway(s, str(sortie), keep_history=True)
    ref.pipeline = ReferencePipeline(s, keep_history=True)
    ref.run()
    assert fast.pipeline.message_count == ref.pipeline.message_count > 10_000
    for kind in ("filtered", "smoothed"):
        a = fast.pipeline.profile_tables() if kind == "filtered" else fast.pipeline.smoothed_profiles()
        b = ref.pipeline.profile_tables() if kind == "filtered" else ref.pipeline.smoothed_profiles()
        for name in a:
            assert a[name]["count"].sum() > 100, (kind, name)
            np.testing.assert_array_equal(a[name]["count"], b[name]["count"], err_msg=f"{kind} {name}")
            for col in ("error_deg", "sigma_deg"):
                np.testing.assert_allclose(a[name][col], b[name][col], rtol=0, atol=1e-9, err_msg=f"{kind} {name}")
    # the smoother did something: the smoothed profile is not the filtered one
    f20, s20 = fast.pipeline.profile_tables()["20"], fast.pipeline.smoothed_profiles()["20"]
    assert np.nanmax(np.abs(f20["error_deg"] - s20["error_deg"])) > 1e-3


def test_the_backward_pass_rebuilds_the_steps_the_forward_pass_kept(sortie):
    """The smoother takes the forward pass's Phi, Qd for its recent segments and rebuilds the
    older ones from their kinematics: with only the last 50 kept (the rest rebuilt, as in a
    sortie longer than the cache) the smoothed profiles are the same."""
    s = config.load()
    gw = Gateway(s, str(sortie), keep_history=True)
    gw.run()
    kept = gw.pipeline.smoothed_profiles()
    for tr in gw.pipeline.tracks.values():
        h = tr.history
        assert len(h.recent) == len(h.segments) > 100  # every segment's steps were kept
        h.recent = deque(list(h.recent)[-50:], maxlen=h.recent.maxlen)
    rebuilt = gw.pipeline.smoothed_profiles()
    for name in kept:
        assert kept[name]["count"].sum() > 100
        for col in ("error_deg", "sigma_deg"):
            np.testing.assert_allclose(rebuilt[name][col], kept[name][col], rtol=0, atol=1e-9, err_msg=name)


@pytest.mark.parametrize("treatment", ["consider", "noise", "drop"])
def test_filters_share_a_step_only_when_their_process_models_agree(treatment):
    """Sharing Phi, Qd is exact where it happens: each filter's own discretisation is the one it
    was handed; consider filters carry the full model (one Van Loan for all), noise and drop
    filters their own."""
    s = config.load(overrides={"filter.reduced_treatment": treatment})
    p = Pipeline(s)
    A = system_matrix_for(s, 0.9, 60.0, -20.0, 1.0, -0.5)
    shared = p._discretise(A, 1.0)
    for tr, (Phi, Qd) in zip(p.tracks.values(), shared, strict=True):
        own = process_model(s, tr.filt.design, A, 1.0)
        np.testing.assert_array_equal(Phi, own[0])
        np.testing.assert_array_equal(Qd, own[1])
    distinct = {id(Phi) for Phi, _ in shared}
    assert len(distinct) == (1 if treatment == "consider" else 3)


# ---------------------------------------------------------------------------------------------
# light decode == pymavlink decode
# ---------------------------------------------------------------------------------------------

MUTATIONS = ("float_field", "int_field", "length", "msgid", "duplicate", "drop", "seq", "sysid", "signed_flag",
             "flip", "truncate", "noise")
"""fuzz.mutate's single-frame mutations: most keep the CRC valid, so they reach decode and
validation; the last three damage the frame (what salvage skips)."""


@pytest.fixture(scope="module")
def hostile(sortie, tmp_path_factory) -> Path:
    """The sortie with one record in 25 mutated and one in 200 swapped with its successor."""
    rng = random.Random(11)
    recs = [(r.t_unix_s, r.raw) for r in logs.open_log(sortie)]
    for k in range(100, len(recs) - 1):
        if rng.random() < 1 / 200:
            recs[k], recs[k + 1] = recs[k + 1], recs[k]  # arrival out of time order
    out = bytearray()
    for k, (t, raw) in enumerate(recs):
        frames = [raw]
        if k >= 100 and rng.random() < 1 / 25:  # the aircraft is heard first
            _, a, b, i, value = fuzz.random_mutation(rng)
            frames = fuzz.mutate(frames, rng.choice(MUTATIONS), i, a, b, value)
        for f in frames:  # tlog records by hand: TlogWriter refuses a damaged frame
            out += struct.pack(">Q", int(t * 1e6) & ~3) + f
    path = tmp_path_factory.mktemp("hostile") / "hostile.tlog"
    path.write_bytes(bytes(out))
    return path


def _same(va, vb) -> bool:
    return type(va) is type(vb) and (va == vb or (isinstance(va, float) and math.isnan(va) and math.isnan(vb)))


@pytest.mark.parametrize("which", ["sortie", "hostile"])
def test_light_decode_equals_pymavlink_on_every_message(which, request):
    path = request.getfixturevalue(which)
    mod = dialect.load()
    ids = gateway._ids_for(mod, gateway.PIPELINE_INPUTS)
    fast, plain = make_decoder(mod, ids), mod.MAVLink(None)
    seen: Counter[str] = Counter()
    for rec in logs.open_log(path, salvage=True, crc_extra=logs.crc_extra_map(mod, ids), msgids=ids):
        try:
            b = plain.decode(bytearray(rec.raw))
        except Exception:
            b = None
        try:
            a = fast(rec.raw)
        except Exception:
            a = None
        assert (a is None) == (b is None), rec.offset
        if a is None:
            seen["refused"] += 1
            continue
        assert a.get_type() == b.get_type() and a.get_msgId() == b.get_msgId(), rec.offset
        for f in b.get_fieldnames():
            assert _same(getattr(a, f), getattr(b, f)), (rec.offset, a.get_type(), f)
        assert a.get_header().__dict__ == b.get_header().__dict__
        assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq(), a.get_signed(), a.get_crc()) == \
               (b.get_srcSystem(), b.get_srcComponent(), b.get_seq(), b.get_signed(), b.get_crc())
        assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf()) and bytes(a.get_payload()) == bytes(b.get_payload())
        da, db = a.to_dict(), b.to_dict()
        assert da.keys() == db.keys() and all(_same(da[k], db[k]) for k in db), rec.offset
        if isinstance(a, LightMessage):
            size, n = type(a).unpacker.size, rec.raw[1]
            seen["light"] += 1
            seen["short" if n < size else "long" if n > size else "full"] += 1
    assert seen["light"] > 10_000 and seen["short"] > 100  # MAVLink 2 drops trailing zeros: some are short
    if which == "hostile":
        assert seen["long"] > 10, seen  # lengthened payloads, cut as pymavlink cuts them


@pytest.mark.parametrize("which", ["sortie", "hostile"])
def test_process_reports_the_same_with_pymavlink_decoding(which, request, tmp_path, monkeypatch, capsys):
    """The whole command, light decode against pymavlink's for every message: the same report,
    rejects counted alike."""
    path = request.getfixturevalue(which)
    docs = []
    for name in ("light", "pymavlink"):
        if name == "pymavlink":
            monkeypatch.setattr(gateway, "make_decoder", lambda mod, ids: make_decoder(mod, ()))
        assert cli.main(["process", str(path), "--salvage", "--out", str(tmp_path / name)]) == 0
        docs.append(json.loads((tmp_path / name / "report.json").read_text()))
    capsys.readouterr()
    light, plain = docs
    assert light == plain
    rejects = light["link"]["rejects"]
    if which == "sortie":
        assert rejects == {}
    else:  # the mutations reached every layer of validation
        assert {"bad_length", "non_finite", "out_of_range", "other_source", "duplicate"} <= rejects.keys(), rejects
    assert all(f["bins_filled"] > 10 for f in light["filters"].values())


# ---------------------------------------------------------------------------------------------
# the batching of a feed never changes the result
# ---------------------------------------------------------------------------------------------

SPOOF = {"gnss.enabled": True, "faults.gnss_spoof_m": 200.0, "faults.gnss_spoof_start_s": 60.0,
         "faults.gnss_spoof_ramp_s": 200.0}


def test_gnss_fixes_are_processed_alike_however_the_messages_are_batched(tmp_path):
    """A live link hands the pipeline whatever has arrived; a log, thousands of messages at a
    time. A GNSS fix stamped at a filter step or a shot must meet the same filter state either
    way (here: one message at a time against whole chunks), so the spoof check sees the same
    numbers and decides at the same fix."""
    from vorcal_link import integrity, model
    from vorcal_link.filters import DESIGNS, FilterDesign

    s = config.load(overrides=SPOOF)
    log = tmp_path / "gnss.tlog"
    sets = [a for k, v in SPOOF.items() for a in ("--set", f"{k}={str(v).lower()}")]
    assert cli.main(["sim", "--out", str(log), "--rate", "max", "--duration", "400", *sets]) == 0
    designs = [DESIGNS["20"], FilterDesign("20g", model.STATES, uses=("laser", "gnss"))]
    checks: dict[str, list] = {}
    check = integrity.GnssIntegrity.check

    runs = {}
    for kind in ("chunks", "one by one"):
        seen = checks.setdefault(kind, [])

        def recording(self, fix, x, P, *a, _seen=seen):
            out = check(self, fix, x, P, *a)
            _seen.append((fix.t, self.info.last_d2))
            return out

        gw = Gateway(s, str(log), designs=designs, keep_history=True)
        if kind == "one by one":
            gw.pipeline = ReferencePipeline(s, designs=designs, keep_history=True)
        integrity.GnssIntegrity.check = recording
        try:
            gw.run()
        finally:
            integrity.GnssIntegrity.check = check
        runs[kind] = gw.pipeline
    a, b = runs["chunks"], runs["one by one"]
    assert len(checks["chunks"]) > 300 and checks["chunks"] == checks["one by one"]
    assert a.integrity.info.detected_t is not None and a.integrity.info.detected_t == b.integrity.info.detected_t
    for name in ("20", "20g"):
        np.testing.assert_array_equal(a.tracks[name].filt.x, b.tracks[name].filt.x)
        np.testing.assert_array_equal(a.tracks[name].filt.P, b.tracks[name].filt.P)
