"""The fast paths give the same profiles as a plain reference path on the same recorded sortie.

Fast (what `vorcal process` runs): messages in batches of thousands, VOR samples placed several
at a time, the whole steps of a feed discretised in one stacked call, one Phi, Qd per step
shared by the filters with the same process model, each step's Phi and Qd rebuilt on the
backward pass from stored kinematics, x and P kept only where an update changed them, our own
RTS. Reference: one message at a time (so every VOR sample is handled on its own, the moment it
can be placed), each filter discretising its own step alone, every record's x, P, Phi and Qd
kept exactly as the forward pass composed them, and filterpy's ``rts_smoother``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import rts_smoother

from vorcal_link import cli, config
from vorcal_link.estimator import system_matrix_for
from vorcal_link.filters import process_model
from vorcal_link.gateway import Gateway
from vorcal_link.pipeline import Pipeline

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
