"""Filter designs: the full 20-state filter and reduced filters as selections of its states.

A reduced filter is not a second model. It keeps a subset of the model's states and takes its
matrices from the same A, Q, D, R. What it does with the states it drops is selectable:

* ``noise``: each dropped Markov state becomes extra white noise where it acts. Instrument
  errors act through A, so they add A_kd diag(q_eq) A_kd^T to the process noise of the kept
  states, with q_eq = 2 sigma^2 min(T, horizon) (the low-frequency density of the Markov
  process, capped so a 5 h bias is not treated as a random walk for 5 h). Altitude and range
  errors act through D, so they add D_d diag(sigma^2) D_d^T to R.
* ``consider`` (Schmidt-Kalman): the filter carries all 20 states in its covariance but never
  updates the dropped ones (their gain rows are zero), so its claimed sigma stays honest.
* ``drop``: the dropped states are ignored (no added noise); the plain reduced-order filter.

Each design may choose its treatment; without one it takes the scenario's
``filter.reduced_treatment``. A scenario may define more designs by name (``[filters.NAME]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import model
from .config import ConfigError, Scenario
from .trajectory import Trajectory

INS = model.STATES[:7]
TREATMENTS = ("noise", "consider", "drop")
MAX_SIDE_BY_SIDE = 6
"""Filters one gateway runs at once (the dashboard has a key for each, 1 to 6)."""


@dataclass(frozen=True)
class FilterDesign:
    """A filter: which of the model's states it estimates, and how it treats the rest.

    ``treatment`` None means the scenario's ``filter.reduced_treatment``; ``noise_scale``
    multiplies the noise that dropped states add under the ``noise`` treatment.
    """

    name: str
    keep: tuple[str, ...]
    treatment: str | None = None
    noise_scale: float = 1.0

    @property
    def n(self) -> int:
        return len(self.keep)

    @property
    def indices(self) -> np.ndarray:
        return np.array([model.IDX[k] for k in self.keep])

    @property
    def dropped(self) -> np.ndarray:
        return np.array([i for i in range(model.N) if model.STATES[i] not in self.keep], int)


# Why these states (docs/FILTERS.md has the numbers, `vorcal paper` regenerates them): the 7 INS
# errors carry the position we want. Of the 13 Markov states, dropping one at a time and
# computing the true calibration sigma against the full truth shows that the accelerometer
# biases and scale factors cost most: on an orbit the centripetal acceleration turns round, so
# a scale factor looks like a tilt that moves with bearing, and a bias confounds the tilt that
# gyrocompassing reads the heading from. The east gyro drift comes next (it is what limits
# gyrocompassing). The 10-state filter keeps the three that cost most (a greedy search over all
# 3-of-13 choices picks the same set); the 12-state filter adds sa_E and nw_E.
DESIGNS: dict[str, FilterDesign] = {
    "20": FilterDesign("20", model.STATES),
    "12": FilterDesign("12", INS + ("na_N", "na_E", "sa_N", "sa_E", "nw_E")),
    "10": FilterDesign("10", INS + ("na_N", "na_E", "sa_N")),
}


def label(name: str) -> str:
    """How a filter is named in tables: '12' -> '12-state'; a user's name stays as it is."""
    return f"{name}-state" if name.isdigit() else name


def treatment(s: Scenario, design: FilterDesign) -> str:
    """What ``design`` does with the states it drops: its own choice or the scenario's."""
    return design.treatment or s.filter.reduced_treatment


def design_from_spec(name: str, spec) -> FilterDesign:
    """A :class:`FilterDesign` from a scenario's ``[filters.NAME]`` (a config.FilterSpec)."""
    unknown = [k for k in spec.keep if k not in model.IDX]
    if unknown:
        markov = ", ".join(k for k in model.STATES if k not in INS)
        raise ConfigError(f"filters.{name}.keep: unknown state '{unknown[0]}' (choose from {markov})")
    keep = tuple(k for k in model.STATES if k in INS or k in spec.keep)  # the model's order
    return FilterDesign(name, keep, spec.treatment or None, float(spec.noise_scale))


def available(s: Scenario | None = None) -> dict[str, FilterDesign]:
    """The built-in designs and the scenario's own ``[filters.NAME]``, by name."""
    out = dict(DESIGNS)
    for name, spec in (s.filters if s is not None else {}).items():
        if name in DESIGNS:
            raise ConfigError(f"filters.{name}: '{name}' is a built-in filter; give yours another name")
        out[name] = design_from_spec(name, spec)
    return out


def parse_filters(text: str, s: Scenario | None = None) -> list[FilterDesign]:
    """'20,12,mine' -> designs, built-in or the scenario's; raises ConfigError naming an unknown
    or repeated filter, or more than :data:`MAX_SIDE_BY_SIDE`."""
    known = available(s)
    names = [p.strip() for p in text.split(",") if p.strip()]
    if not names:
        raise ConfigError("no filter given")
    for name in names:
        if name not in known:
            raise ConfigError(f"unknown filter '{name}' (choose from {', '.join(known)}; define more in the "
                              "scenario as [filters.NAME])")
        if names.count(name) > 1:
            raise ConfigError(f"filter '{name}' given twice")
    if len(names) > MAX_SIDE_BY_SIDE:
        raise ConfigError(f"{len(names)} filters given; at most {MAX_SIDE_BY_SIDE} run side by side")
    return [known[n] for n in names]


@dataclass
class ModelSeries:
    """Discrete model along a trajectory: step k goes from t[k] to t[k+1]."""

    t: np.ndarray  # (K+1,)
    Phi: np.ndarray  # (K, n, n)
    Qd: np.ndarray  # (K, n, n)
    D: np.ndarray  # (K+1, 3, n)
    R: np.ndarray  # (K+1, 3, 3)
    P0: np.ndarray  # (n, n)

    @property
    def n(self) -> int:
        return self.P0.shape[-1]


def system_matrices(s: Scenario, traj: Trajectory, which: str, constant: bool = False) -> np.ndarray:
    """A over steps k = 0..K-1 along the trajectory (the mean of its ends), or one A at zero
    velocity (§6 f)."""
    if constant:
        z = np.zeros(len(traj) - 1)
        lat = np.full_like(z, traj.lat[0])
        return model.system_matrix(lat, z, z, z, z, s, which)
    f_n, f_e = model.specific_force(traj.lat, traj.v_n, traj.v_e, traj.a_n, traj.a_e, s)
    A = model.system_matrix(traj.lat, traj.v_n, traj.v_e, f_n, f_e, s, which)
    return 0.5 * (A[:-1] + A[1:])  # mid-step: second-order accurate in the step


def full_series(s: Scenario, traj: Trajectory, which: str, constant: bool = False) -> ModelSeries:
    """The 20-state model along ``traj``; ``which`` is the A variant (paper or full)."""
    dt = float(traj.t[1] - traj.t[0])
    A = system_matrices(s, traj, which, constant)
    if constant:
        Phi1, Qd1 = model.discretize(A[0], model.process_noise_intensity(s), dt)
        Phi, Qd = np.broadcast_to(Phi1, A.shape), np.broadcast_to(Qd1, A.shape)
    else:
        Phi, Qd = model.discretize(A, model.process_noise_intensity(s), dt)
    station = model.Station.from_scenario(s)
    D = model.measurement_matrix(traj.lat, traj.lon, traj.alt, station)
    R = np.broadcast_to(model.measurement_noise(s), (len(traj), 3, 3))
    return ModelSeries(traj.t, Phi, Qd, D, R, model.initial_covariance(s))


def filter_series(s: Scenario, traj: Trajectory, design: FilterDesign) -> ModelSeries:
    """What ``design`` believes along ``traj``: its own Phi, Qd, D, R, P0."""
    dt = float(traj.t[1] - traj.t[0])
    A = system_matrices(s, traj, s.filter.model, s.filter.constant_transition)
    if s.filter.constant_transition:
        Phi1, Qd1 = process_model(s, design, A[:1], dt)
        steps = A.shape[:1]
        Phi, Qd = np.broadcast_to(Phi1[0], steps + Phi1.shape[1:]), np.broadcast_to(Qd1[0], steps + Qd1.shape[1:])
    else:
        Phi, Qd = process_model(s, design, A, dt)
    station = model.Station.from_scenario(s)
    D_full = model.measurement_matrix(traj.lat, traj.lon, traj.alt, station)
    D, R = measurement_model(s, design, D_full)
    P0 = model.initial_covariance(s)
    k = filter_indices(s, design)
    return ModelSeries(traj.t, Phi, Qd, D, R, P0[np.ix_(k, k)])


def filter_indices(s: Scenario, design: FilterDesign) -> np.ndarray:
    """Model states the filter carries: its kept states, or all 20 for a consider filter."""
    if design.n == model.N or treatment(s, design) == "consider":
        return np.arange(model.N)
    return design.indices


def added_noise(s: Scenario, design: FilterDesign) -> tuple[np.ndarray, np.ndarray]:
    """Equivalent white-noise intensity q_eq and variance sigma^2 of the dropped states, times
    the design's ``noise_scale`` (both zero for the ``drop`` treatment)."""
    dropped = design.dropped
    tau, sig = model.markov_parameters(s)
    tau_all, sig_all = np.ones(model.N), np.zeros(model.N)
    tau_all[model.MARKOV], sig_all[model.MARKOV] = tau, sig
    scale = 0.0 if treatment(s, design) == "drop" else design.noise_scale
    q_eq = 2 * sig_all[dropped] ** 2 * np.minimum(tau_all[dropped], s.filter.added_noise_horizon_s)
    return scale * q_eq, scale * sig_all[dropped] ** 2


@dataclass(frozen=True)
class ProcessConstants:
    """What :func:`process_model` needs from a design besides A: computed once per filter, not
    once per step."""

    keep: np.ndarray  # model indices the filter carries
    dropped: np.ndarray  # model indices turned into white noise (empty for full and consider)
    Qc: np.ndarray  # Qc[keep, keep]
    q_eq: np.ndarray  # equivalent white-noise intensity of each dropped state


def process_constants(s: Scenario, design: FilterDesign) -> ProcessConstants:
    Qc = model.process_noise_intensity(s)
    k = filter_indices(s, design)
    if len(k) == model.N:
        return ProcessConstants(k, np.zeros(0, int), Qc, np.zeros(0))
    q_eq, _ = added_noise(s, design)
    return ProcessConstants(k, design.dropped, Qc[np.ix_(k, k)], q_eq)


def process_model(s: Scenario, design: FilterDesign, A: np.ndarray, dt: float,
                  const: ProcessConstants | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Phi and Qd (..., n, n) of ``design`` over ``dt`` from the full A (..., 20, 20).

    A full or consider filter discretises the whole model. A reduced filter keeps the rows and
    columns of its states and adds A_kd diag(q_eq) A_kd^T for the dropped instrument errors.
    Its Phi is the kept block of the full model's Phi (the dropped Markov states are driven by
    noise only, so A is block triangular); its Qd is its own. ``const`` is
    :func:`process_constants`, for callers that step many times.
    """
    c = process_constants(s, design) if const is None else const
    if not len(c.dropped):
        return model.discretize(A, c.Qc, dt)
    k, d = c.keep, c.dropped
    A_kk = A[..., k[:, None], k]
    A_kd = A[..., k[:, None], d]
    Qc_f = c.Qc + A_kd @ (c.q_eq[:, None] * np.swapaxes(A_kd, -1, -2))
    return model.discretize(A_kk, Qc_f, dt)


def measurement_model(s: Scenario, design: FilterDesign, D_full: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D (..., 3, n) and R (..., 3, 3) of ``design``: dropped states that enter the
    measurements (altitude and range errors) become measurement noise D_d diag(sigma^2) D_d^T."""
    R = np.broadcast_to(model.measurement_noise(s), D_full.shape[:-2] + (3, 3))
    k = filter_indices(s, design)
    if len(k) == model.N:
        return D_full, R
    d = design.dropped
    _, var = added_noise(s, design)
    D_d = D_full[..., :, d]
    return D_full[..., :, k], R + D_d @ (var[:, None] * np.swapaxes(D_d, -1, -2))


def gain_mask(s: Scenario, design: FilterDesign) -> np.ndarray | None:
    """Schmidt-Kalman: zero gain on the dropped states of a consider filter."""
    if design.n == model.N or treatment(s, design) != "consider":
        return None
    return np.isin(np.arange(model.N), design.indices).astype(float)


def state_selection(s: Scenario, design: FilterDesign) -> np.ndarray:
    """S (n x 20): filter state = S @ model state (identity for full and consider filters)."""
    k = filter_indices(s, design)
    S = np.zeros((len(k), model.N))
    S[np.arange(len(k)), k] = 1.0
    return S
