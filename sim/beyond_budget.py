"""What sets sigma_cal with a second surveyed target: an error budget by source, the survey
sensitivity, and what it would take to reach a given sigma_cal.

The covariance analysis of a filter with fixed gains is linear in the truth's sources (the
initial errors P0, the driving noise Qd, the measurement noise R), so switching one source on
at a time and everything else off splits the true calibration variance exactly
(:func:`vorcal_link.analysis.true_covariance`); the parts add up to the total. Here the split
is finer than :func:`vorcal_link.analysis.error_budget`: the initial INS errors by kind
(position, velocity, tilt, heading), each Markov process, and each measurement noise per
target (range, azimuth, elevation on the VOR and on each reflector).

Survey errors are not states of the model: the station and the reflectors are taken as
surveyed exactly, by the filter and by the simulator alike. Their effect is a deterministic
bias that propagates through the filter's gains: a target placed at T + d in the filter but at
T in truth makes each of its shots read b = -B d off the filter's model (B = dh/dT, by central
differences of the measurement model with the target moved), so the error sensitivity
J = d(x - x_hat)/d(d) obeys J <- Phi J between updates and J <- J - K (D J - B) at each. A
station surveyed at S + d also moves the point the bearing is taken from, so its calibration
error is the cross-range part of (position error - d). The variance a survey sigma adds is
sigma^2 |g|^2, with g the bearing error per metre.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from vorcal_link import analysis, geometry, model
from vorcal_link.config import Scenario
from vorcal_link.filters import full_series, measurement_blocks, system_matrices
from vorcal_link.measurements import expected_measurement

from .trajectory import generate

INITIAL = {"initial position": ("dr_N", "dr_E"), "initial velocity": ("dv_N", "dv_E"),
           "initial tilt": ("eps_N", "eps_E"), "initial heading": ("eps_Z",)}
GROUPS = {
    "laser and resolver noise": ("range noise", "azimuth noise", "elevation noise"),
    "gyro errors": ("nw_", "sw_"),
    "accelerometer errors": ("na_", "sa_"),
    "initial INS errors": tuple(INITIAL),
    "baro": ("dh1", "dh2"),
    "laser range bias": ("dR",),
    "resolver azimuth bias": ("b_az",),
}
"""How the sources add up into groups (a source belongs to the first group one of whose
prefixes it starts with)."""


@dataclasses.dataclass
class Setup:
    """One covariance analysis of the 20-state filter and what the budget needs from it."""

    s: Scenario
    traj: object
    result: analysis.FilterResult
    truth: object  # ModelSeries of the truth
    targets: np.ndarray  # (K+1,) target of each laser shot, -1 none
    bearing: np.ndarray
    rho: np.ndarray
    k2: int  # step of sigma_cal at the study's last circuit count
    last: np.ndarray  # (K+1,) bool: update steps of the last circuit


def setup(s: Scenario, design, circuits: float = 2.0) -> Setup:
    traj = generate(s, s.filter.step_s)
    truth = full_series(s, traj, s.truth.model)
    r = analysis.analyse(s, traj, [design], truth=truth)[design.name]
    bearing, rho = traj.bearing_from(model.Station.from_scenario(s))
    progress = analysis.bearing_progress(s, traj) / 360.0
    (k2,) = analysis.at_circuits(s, traj, [circuits])
    last = r.measured & (progress >= max(progress[k2] - 1.0, 0.0)) & (np.arange(len(traj)) <= k2)
    return Setup(s, traj, r, truth, analysis.laser_targets(s, traj), bearing, rho, k2, last)


def target_name(s: Scenario, i: int) -> str:
    return "VOR" if i == 0 else (s.targets[i - 1].name or f"target {i}")


def sources(u: Setup) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Each source alone as (P0, Qd (K, n, n), R (K+1, m, m)) of the truth."""
    s, truth = u.s, u.truth
    space = model.state_space(s)
    n = space.n
    p0 = np.diag(truth.P0)
    zero_Q, zero_R = np.zeros_like(truth.Qd), np.zeros_like(truth.R)
    out = {}
    for name, states in INITIAL.items():
        on = np.isin(np.arange(n), [space.idx[k] for k in states])
        out[name] = (np.diag(np.where(on, p0, 0.0)), zero_Q, zero_R)
    A = system_matrices(s, u.traj, s.truth.model)
    dt = float(u.traj.t[1] - u.traj.t[0])
    qc = np.diag(model.process_noise_intensity(s))
    for i in range(7, n):
        on = (np.arange(n) == i).astype(float)
        _, Qd_i = model.discretize(A, np.diag(qc * on), dt)
        out[space.names[i]] = (np.diag(p0 * on), Qd_i, zero_R)
    parts = analysis.noise_parts(s, u.traj, truth.R)  # each sensor's own noise, the resolvers' mapped
    for target in sorted({0, *s.sensors.target_cycle}):
        shots = u.targets == target
        for j, row in enumerate(model.MEASUREMENTS):
            R = zero_R.copy()
            R[shots] = parts[j, shots]
            out[f"{row} noise, {target_name(s, target)}"] = (np.zeros((n, n)), zero_Q, R)
    names = [nm for kind, rows in measurement_blocks(s) for nm in analysis.ROW_NAMES[kind][:rows]]
    for j in range(3, len(names)):  # GNSS rows, where the scenario has them
        out[f"{names[j]} noise"] = (np.zeros((n, n)), zero_Q, parts[j])
    return out


def budget(u: Setup) -> dict[str, dict[str, float]]:
    """Source -> its part of sigma_cal (deg): at the study's circuit count (``at``) and as the
    rms over the updates of the last circuit (``last_rms``). Both add in quadrature to the
    total, which is returned as the source ``total``."""
    r = u.result
    filt, gains, measured = r.series, r.claimed.gains, r.available
    out = {}
    for name, (P0, Qd, R) in sources(u).items():
        truth = dataclasses.replace(u.truth, P0=P0, Qd=Qd, R=R)  # the same Phi and D arrays
        run = analysis.true_covariance(truth, filt, np.eye(filt.n), gains, measured)
        v = analysis.cal_sigma_deg(run.post[:, :2, :2], u.bearing, u.rho)
        out[name] = {"at": float(v[u.k2]), "last_rms": float(np.sqrt(np.mean(v[u.last] ** 2)))}
    v = r.cal_sigma_true_post_deg
    out["total"] = {"at": float(v[u.k2]), "last_rms": float(np.sqrt(np.mean(v[u.last] ** 2)))}
    return out


def grouped(parts: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    """The budget's sources added in quadrature by :data:`GROUPS` (the rest under 'other')."""
    out: dict[str, dict[str, float]] = {}
    for name, p in parts.items():
        if name == "total":
            continue
        group = next((g for g, prefixes in GROUPS.items() if name.startswith(prefixes)), "other")
        acc = out.setdefault(group, {"at": 0.0, "last_rms": 0.0})
        for key in acc:
            acc[key] = float(np.hypot(acc[key], p[key]))
    return out


class _Point:
    """A surveyed point given only by its ECEF position (what the measurement model reads)."""

    def __init__(self, ecef: np.ndarray):
        self.ecef = ecef


def target_jacobian(lat, lon, alt, target: model.Station, step_m: float = 1.0) -> np.ndarray:
    """B (..., 3, 3) = d h / d T: range, LOS azimuth, elevation per metre of the target moved
    north, east, down (at its own position), by central differences of the measurement model."""
    C = geometry.ecef_to_ned_matrix(target.lat, target.lon)  # NED <- ECEF at the target
    x0 = np.zeros(np.shape(lat) + (model.N,))
    cols = []
    for axis in range(3):
        d = C[axis] * step_m  # the NED unit vector in ECEF
        hp = expected_measurement(x0, lat, lon, alt, _Point(target.ecef + d))
        hm = expected_measurement(x0, lat, lon, alt, _Point(target.ecef - d))
        diff = hp - hm
        diff[..., 1] = model.wrap_pi(diff[..., 1])
        cols.append(diff / (2 * step_m))
    return np.stack(cols, axis=-1)


def bias_response(u: Setup, b: np.ndarray, E: np.ndarray | None = None) -> np.ndarray:
    """(K+1, p) bearing error (deg) just after each step per unit of p constant biases that
    put ``b`` (K+1, 3, p) on the laser rows of each shot off the filter's model: the error
    sensitivity J = d(x - x_hat)/d(bias) obeys J <- Phi J between updates and J <- J - K (D J + b)
    at each; ``E`` (2, p) is what the biases move the point the bearing is taken from by (m)."""
    r, traj = u.result, u.traj
    fs, gains = r.series, r.claimed.gains
    p = b.shape[-1]
    J = np.zeros((fs.n, p))
    E = np.zeros((2, p)) if E is None else E
    c = np.stack([-np.sin(u.bearing), np.cos(u.bearing)], axis=-1)
    rows = np.zeros((fs.D.shape[-2], p))
    out = np.zeros((len(traj), p))
    for k in range(len(traj)):
        if k in gains:
            rows[:3] = b[k] * r.available[k, :3, None]
            J = J - gains[k] @ (fs.D[k] @ J + rows)
        out[k] = np.degrees(c[k] @ (J[:2] - E) / u.rho[k])
        if k < len(traj) - 1:
            J = fs.Phi[k] @ J
    return out


def survey_sensitivity(u: Setup, target: int) -> np.ndarray:
    """(K+1, 3) bearing error (deg) per metre of survey error of ``target`` (0 the station)
    north, east, down: its shots read -B d off the filter's model, and for the station the
    bearing is taken from the surveyed point."""
    traj = u.traj
    B = np.zeros((len(traj), 3, 3))
    shots = np.flatnonzero(u.targets == target)
    if len(shots):
        B[shots] = target_jacobian(traj.lat[shots], traj.lon[shots], traj.alt[shots],
                                   model.targets(u.s)[target])
    E = np.zeros((2, 3))
    if target == 0:
        E[0, 0] = E[1, 1] = 1.0
    return bias_response(u, -B, E)


def azimuth_bias_response(u: Setup) -> np.ndarray:
    """(K+1,) bearing error (deg) per radian of a resolver azimuth bias the filter does not carry."""
    b = np.zeros((len(u.traj), 3, 1))
    b[u.targets >= 0, 1, 0] = 1.0
    return bias_response(u, b)[:, 0]


def survey_lines(u: Setup) -> dict[str, dict[str, float]]:
    """Per surveyed point: bearing error per metre north, east, down at the study's circuit
    count, and the sigma_cal one metre of survey sigma per axis adds there (deg)."""
    out = {}
    for target in sorted({0, *u.s.sensors.target_cycle}):
        g = survey_sensitivity(u, target)[u.k2]
        out[target_name(u.s, target)] = {"per_m_north": float(g[0]), "per_m_east": float(g[1]),
                                         "per_m_down": float(g[2]), "sigma_per_m_each_axis": float(np.linalg.norm(g))}
    return out


def sigma_cal(s: Scenario, design, circuits: float = 2.0) -> dict[str, float]:
    """sigma_cal (true, deg) at ``circuits`` and the mean over the updates of the last circuit."""
    u = setup(s, design, circuits)
    v = u.result.cal_sigma_true_post_deg
    return {"at": float(v[u.k2]), "last_mean": float(v[u.last].mean())}


def _value(s: Scenario, key: str) -> float:
    section, name = key.split(".")
    return float(getattr(getattr(s, section), name))


def needed(s: Scenario, design, keys: str | tuple[str, ...], lo: float, hi: float, goal: float,
           which: str = "at", circuits: float = 2.0, rel_tol: float = 0.01) -> float | None:
    """The largest value v in [lo, hi] at which sigma_cal (``which``: 'at' or 'last_mean') meets
    ``goal``, by bisection (sigma_cal grows with a sensor sigma); None if even ``lo`` misses it.
    With one scenario key, v is its value; with several, v is a factor on all of their values
    in ``s`` (the sensors made better together)."""
    def scenario(v: float) -> Scenario:
        if isinstance(keys, str):
            return s.replace(**{keys: v})
        return s.replace(**{k: v * _value(s, k) for k in keys})

    def ok(v: float) -> bool:
        return sigma_cal(scenario(v), design, circuits)[which] <= goal

    if ok(hi):
        return hi
    if not ok(lo):
        return None
    while hi - lo > rel_tol * lo:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo
