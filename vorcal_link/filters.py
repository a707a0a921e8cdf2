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
    """A filter: which of the model's states it estimates, how it treats the rest, and which
    measurement kinds it fuses (:data:`vorcal_link.measurements.KINDS`).

    ``treatment`` None means the scenario's ``filter.reduced_treatment``; ``noise_scale``
    multiplies the noise that dropped states add under the ``noise`` treatment. ``keep`` names
    the paper's states it keeps. The scenario's optional states (azimuth bias, GNSS bias) are
    kept when the design uses the measurement they belong to, unless ``optional`` lists exactly
    which to keep (``()`` keeps none: they are treated as dropped states).
    """

    name: str
    keep: tuple[str, ...]
    treatment: str | None = None
    noise_scale: float = 1.0
    uses: tuple[str, ...] = ("laser",)
    optional: tuple[str, ...] | None = None

    def states(self, space: model.StateSpace) -> tuple[str, ...]:
        """The states of ``space`` this design estimates: ``keep`` in its order, then the
        optional states it keeps in model order."""
        extra = []
        for name in space.optional:
            owner = "laser" if name in model.AZIMUTH_BIAS else "gnss"
            wanted = (name in self.optional) if self.optional is not None else (owner in self.uses)
            if wanted and name not in self.keep:
                extra.append(name)
        return tuple(k for k in self.keep if k in space.idx) + tuple(extra)

    def uses_kind(self, kind: str) -> bool:
        return kind in self.uses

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
    "10": FilterDesign("10", INS + ("na_N", "sa_N", "sa_E")),
}


def label(name: str) -> str:
    """How a filter is named in tables: '12' -> '12-state'; a user's name stays as it is."""
    return f"{name}-state" if name.isdigit() else name


def treatment(s: Scenario, design: FilterDesign) -> str:
    """What ``design`` does with the states it drops: its own choice or the scenario's."""
    return design.treatment or s.filter.reduced_treatment


OPTIONAL_STATES = model.AZIMUTH_BIAS + model.GNSS_BIAS


def treatment_summary(s: Scenario, designs: list[FilterDesign]) -> str:
    """The scenario's treatment of dropped states, naming the reduced filters that choose
    another: 'consider (mine: drop)'."""
    space = model.state_space(s)
    own = [f"{d.name}: {treatment(s, d)}" for d in designs
           if len(d.states(space)) < space.n and treatment(s, d) != s.filter.reduced_treatment]
    return s.filter.reduced_treatment + (f" ({', '.join(own)})" if own else "")


def design_from_spec(name: str, spec) -> FilterDesign:
    """A :class:`FilterDesign` from a scenario's ``[filters.NAME]`` (a config.FilterSpec): the
    INS errors and the states ``keep`` lists, optional ones included only if listed."""
    unknown = [k for k in spec.keep if k not in model.IDX and k not in OPTIONAL_STATES]
    if unknown:
        markov = ", ".join(k for k in model.STATES + OPTIONAL_STATES if k not in INS)
        raise ConfigError(f"filters.{name}.keep: unknown state '{unknown[0]}' (choose from {markov})")
    keep = tuple(k for k in model.STATES if k in INS or k in spec.keep)  # the model's order
    optional = tuple(k for k in OPTIONAL_STATES if k in spec.keep)
    return FilterDesign(name, keep, spec.treatment or None, float(spec.noise_scale), uses=tuple(spec.uses),
                        optional=optional)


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
    """Discrete model along a trajectory: step k goes from t[k] to t[k+1].

    The measurement rows are the scenario's blocks stacked (:func:`measurement_blocks`): the
    laser and resolvers (3, on whichever target the schedule aims at, step by step), then GNSS
    position (3) and velocity (2) where enabled. ``kinds`` names the kind of each row.
    """

    t: np.ndarray  # (K+1,)
    Phi: np.ndarray  # (K, n, n)
    Qd: np.ndarray  # (K, n, n)
    D: np.ndarray  # (K+1, m, n)
    R: np.ndarray  # (K+1, m, m)
    P0: np.ndarray  # (n, n)
    kinds: tuple[str, ...] = ("laser",) * 3

    @property
    def n(self) -> int:
        return self.P0.shape[-1]


def measurement_blocks(s: Scenario) -> list[tuple[str, int]]:
    """(kind, rows) of the scenario's stacked measurement vector."""
    out = [("laser", 3)]
    if s.gnss.enabled:
        out.append(("gnss", 3))
        if s.gnss.velocity:
            out.append(("gnss_velocity", 2))
    return out


def row_kinds(s: Scenario) -> tuple[str, ...]:
    return tuple(k for k, m in measurement_blocks(s) for _ in range(m))


def stacked_measurements(s: Scenario, traj: Trajectory, target_at: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
    """D (K+1, m, n) and R (K+1, m, m) of every row at x = 0 along ``traj``.

    The laser rows at step k are those of the target the schedule aims at then
    (``target_at``, default :func:`vorcal_link.analysis.laser_targets`). GNSS faster than the
    filter step is fused as one fix per step of R / (rate x step) (white noise averages; the bias
    does not, and is a state).
    """
    from . import analysis, measurements

    space = model.state_space(s)
    if target_at is None:
        target_at = analysis.laser_targets(s, traj)
    nav = measurements.Nav(traj.lat, traj.lon, traj.alt)
    laser = laser_nav(s, traj, target_at)
    D_blocks, R_blocks = [], []
    sights = {i: measurements.TargetSight.from_scenario(s, i) for i in sorted({0, *s.sensors.target_cycle})}
    D_laser = np.zeros((len(traj), 3, space.n))
    for i, sight in sights.items():
        on = (target_at == i) | ((target_at < 0) & (i == 0))
        if on.any():
            D_laser[on] = measurement_matrix_at(sight, traj.take(np.flatnonzero(on)))
    D_blocks.append(D_laser)
    R_blocks.append(sights[0].covariance(laser))  # every target's sensors are the same: one R_b
    x0 = np.zeros((len(traj), space.n))
    per_step = max(1.0, s.gnss.rate_hz * s.filter.step_s)
    for kind, _ in measurement_blocks(s)[1:]:
        mm = (measurements.GnssPosition if kind == "gnss" else measurements.GnssVelocity).from_scenario(s)
        D_blocks.append(mm.jacobian(x0, nav))
        R_blocks.append(mm.covariance(nav) / per_step)
    if len(D_blocks) == 1:
        return D_blocks[0], R_blocks[0]
    m = sum(b.shape[1] for b in D_blocks)
    R = np.zeros((len(traj), m, m))
    a = 0
    for Rb in R_blocks:
        R[:, a:a + Rb.shape[-1], a:a + Rb.shape[-1]] = Rb
        a += Rb.shape[-1]
    return np.concatenate(D_blocks, axis=1), R


def laser_nav(s: Scenario, traj: Trajectory, target_at: np.ndarray | None = None):
    """:class:`~vorcal_link.measurements.Nav` of the laser rows along ``traj``, with the frame
    the resolvers read in: the trajectory's attitude as the INS's (roll, pitch 0, heading; the
    analysis has no INS errors) and the true body-frame line of sight to the target aimed at
    (``target_at`` as in :func:`stacked_measurements`; the station where none is). The laser R
    along the trajectory is the body-frame noise mapped with it, and the linear truth draws its
    angle noise through the same map."""
    from . import analysis, measurements

    if target_at is None:
        target_at = analysis.laser_targets(s, traj)
    aimed = np.where(target_at < 0, 0, target_at)
    pitch = np.zeros_like(traj.roll)
    az, el = np.empty(len(traj)), np.empty(len(traj))
    for i in sorted(set(aimed.tolist())):  # not np.unique: its first call imports numpy.ma (about 15 ms)
        on = aimed == i
        az[on], el[on] = measurements.true_body_los(traj.lat[on], traj.lon[on], traj.alt[on], traj.roll[on],
                                                    pitch[on], traj.heading[on], model.targets(s)[i])
    return measurements.Nav(traj.lat, traj.lon, traj.alt, attitude=(traj.roll, pitch, traj.heading),
                            body_los=(az, el))


def measurement_matrix_at(sight, traj: Trajectory) -> np.ndarray:
    """D of one target sight at x = 0 along (part of) a trajectory."""
    from .measurements import measurement_matrix

    return measurement_matrix(traj.lat, traj.lon, traj.alt, sight.target, sight.space)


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
    D, R = stacked_measurements(s, traj)
    return ModelSeries(traj.t, Phi, Qd, D, R, model.initial_covariance(s), row_kinds(s))


def filter_series(s: Scenario, traj: Trajectory, design: FilterDesign, model_series: ModelSeries | None = None
                  ) -> ModelSeries:
    """What ``design`` believes along ``traj``: its own Phi, Qd, D, R, P0.

    ``model_series`` is the whole model along ``traj`` with the filter's dynamics
    (``full_series(s, traj, s.filter.model)``), when the caller has it: a filter that carries
    every state then takes its Phi and Qd as they are (the same Van Loan step, not done again),
    and every filter takes its D and R from it."""
    dt = float(traj.t[1] - traj.t[0])
    full_model = not len(process_constants(s, design).dropped)
    if model_series is not None and full_model and not s.filter.constant_transition:
        Phi, Qd = model_series.Phi, model_series.Qd
    else:
        A = system_matrices(s, traj, s.filter.model, s.filter.constant_transition)
        if s.filter.constant_transition:
            Phi1, Qd1 = process_model(s, design, A[:1], dt)
            steps = A.shape[:1]
            Phi = np.broadcast_to(Phi1[0], steps + Phi1.shape[1:])
            Qd = np.broadcast_to(Qd1[0], steps + Qd1.shape[1:])
        else:
            Phi, Qd = process_model(s, design, A, dt)
    D_full, R_full = (stacked_measurements(s, traj) if model_series is None else (model_series.D, model_series.R))
    D, R = measurement_model(s, design, D_full, R_full)
    P0 = model.initial_covariance(s)
    k = filter_indices(s, design)
    return ModelSeries(traj.t, Phi, Qd, D, R, P0[np.ix_(k, k)], row_kinds(s))


def row_mask(s: Scenario, design: FilterDesign) -> np.ndarray:
    """(m,) bool: the rows of the scenario's measurement vector that ``design`` fuses."""
    return np.array([design.uses_kind(k) for k in row_kinds(s)])


def kept_indices(s: Scenario, design: FilterDesign) -> np.ndarray:
    """Indices in the scenario's state space of the states ``design`` estimates."""
    space = model.state_space(s)
    return np.array([space.idx[k] for k in design.states(space)], int)


def dropped_indices(s: Scenario, design: FilterDesign) -> np.ndarray:
    space = model.state_space(s)
    kept = set(design.states(space))
    return np.array([i for i, k in enumerate(space.names) if k not in kept], int)


def filter_indices(s: Scenario, design: FilterDesign) -> np.ndarray:
    """Model states the filter carries: its kept states, or all of them for a consider filter."""
    n = model.state_space(s).n
    k = kept_indices(s, design)
    if len(k) == n or treatment(s, design) == "consider":
        return np.arange(n)
    return k


def added_noise(s: Scenario, design: FilterDesign) -> tuple[np.ndarray, np.ndarray]:
    """Equivalent white-noise intensity q_eq and variance sigma^2 of the dropped states, times
    the design's ``noise_scale`` (both zero for the ``drop`` treatment)."""
    dropped = dropped_indices(s, design)
    space = model.state_space(s)
    tau_all, sig_all = np.ones(space.n), np.zeros(space.n)
    tau_all[space.markov], sig_all[space.markov] = space.tau, space.sigma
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
    if len(k) == Qc.shape[-1]:
        return ProcessConstants(k, np.zeros(0, int), Qc, np.zeros(0))
    q_eq, _ = added_noise(s, design)
    return ProcessConstants(k, dropped_indices(s, design), Qc[np.ix_(k, k)], q_eq)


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


@dataclass(frozen=True)
class MeasurementConstants:
    """What :func:`measurement_model` needs from a design besides D and R: computed once per
    filter, not once per update."""

    keep: np.ndarray  # model indices the filter carries
    dropped: np.ndarray  # model indices turned into measurement noise
    var: np.ndarray  # their variance (times the design's noise_scale)


def measurement_constants(s: Scenario, design: FilterDesign) -> MeasurementConstants:
    return MeasurementConstants(filter_indices(s, design), dropped_indices(s, design), added_noise(s, design)[1])


def measurement_model(s: Scenario, design: FilterDesign, D_full: np.ndarray,
                      R: np.ndarray | None = None,
                      const: MeasurementConstants | None = None) -> tuple[np.ndarray, np.ndarray]:
    """D (..., m, n) and R (..., m, m) of ``design`` from the model's D_full (..., m, n_model)
    and R (default the laser's, Table 2): dropped states that enter the measurements (altitude
    and range errors, a dropped bias) become measurement noise D_d diag(sigma^2) D_d^T.
    ``const`` is :func:`measurement_constants`, for callers that update many times."""
    if R is None:
        R = model.measurement_noise(s)
    R = np.broadcast_to(R, D_full.shape[:-2] + R.shape[-2:])
    k = filter_indices(s, design) if const is None else const.keep
    if len(k) == D_full.shape[-1]:
        return D_full, R
    d, var = (dropped_indices(s, design), added_noise(s, design)[1]) if const is None else (const.dropped, const.var)
    D_d = D_full[..., :, d]
    return D_full[..., :, k], R + D_d @ (var[:, None] * np.swapaxes(D_d, -1, -2))


def gain_mask(s: Scenario, design: FilterDesign) -> np.ndarray | None:
    """Schmidt-Kalman: zero gain on the dropped states of a consider filter."""
    n = model.state_space(s).n
    kept = kept_indices(s, design)
    if len(kept) == n or treatment(s, design) != "consider":
        return None
    return np.isin(np.arange(n), kept).astype(float)


def state_selection(s: Scenario, design: FilterDesign) -> np.ndarray:
    """S (n_filter x n_model): filter state = S @ model state (identity for full and consider
    filters)."""
    k = filter_indices(s, design)
    S = np.zeros((len(k), model.state_space(s).n))
    S[np.arange(len(k)), k] = 1.0
    return S
