"""Nonlinear truth: a local-level, north-pointing INS mechanization, vectorised over runs.

State per run: latitude, longitude, horizontal velocity (v_N, v_E) and the platform DCM C_n^p
(true NED to platform). The vertical channel is the barometer. On a spherical Earth of radius
r = ``earth.radius_m`` (the error model's Earth):

    lat' = v_N / r,   lon' = v_E / (r cos lat)
    v'   = f_meas - (2 w_ie + w_en) x v               (horizontal; only its down part matters)
    C'   = C [w_in(true) x] - [w_ip x] C,   w_ip = w_cmd + nw + sw * w_cmd,  w_cmd = w_in(lat, v)
    f_p  = C f_n,   f_meas = f_p + na + sa * f_p        (N and E platform axes)

with f_n = (f_N, f_E, -g) the true specific force (:func:`vorcal_link.model.specific_force`) and
w_in = (W cos L + v_E / r, -v_N / r, -W sin L - v_E tan L / r). Integration is RK4 on the
trajectory's step (optionally sub-stepped), with the true motion interpolated between samples
(speed and course linearly, acceleration in the velocity frame, so a steady turn is exact).

To keep integration and sphere-vs-ellipsoid error out of the "INS error", two mechanizations
run with the same integrator and inputs: a perfect one from the true initial state and a
corrupted one. The errors are their difference: dr_N = r (lat_c - lat_p),
dr_E = r cos(lat_p) (lon_c - lon_p), dv = v_c - v_p, exp(-[eps x]) = C_c C_p^T.
"""

from __future__ import annotations

import numpy as np

from vorcal_link import model
from vorcal_link.config import Scenario
from vorcal_link.trajectory import Trajectory

from .sensors import rotation_exp, skew


def rotation_log(R: np.ndarray) -> np.ndarray:
    """phi (..., 3) with exp([phi x]) = R, for rotations below pi/2 (accurate near identity):
    phi = theta / sin(theta) * vee(R - R^T) / 2, theta = atan2(|vee| / 2, (tr R - 1) / 2)."""
    v = 0.5 * np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin_t = np.linalg.norm(v, axis=-1, keepdims=True)
    theta = np.arctan2(sin_t, 0.5 * (np.trace(R, axis1=-2, axis2=-1)[..., None] - 1))
    small = sin_t < 1e-8
    factor = np.where(small, 1 + theta**2 / 6, theta / np.where(small, 1.0, sin_t))
    return factor * v


def markov_paths(
    s: Scenario, t: np.ndarray, runs: int, rng: np.random.Generator | None,
    x0: np.ndarray | None = None, noise: bool = True,
) -> np.ndarray:
    """The 13 Markov states (runs, K+1, 13) at times ``t``, exactly discretised:
    x_{k+1} = e^{-dt/T} x_k + sigma sqrt(1 - e^{-2 dt/T}) n_k. ``x0`` defaults to a stationary
    draw; ``noise=False`` gives the deterministic decay x0 e^{-t/T} (then ``rng`` may be None)."""
    tau, sig = model.markov_parameters(s)
    if x0 is None:
        x0 = rng.standard_normal((runs, len(tau))) * sig
    dt = np.diff(t)[:, None]
    phi = np.exp(-dt / tau)  # (K, 13)
    q = sig * np.sqrt(1 - phi**2)
    out = np.empty((runs, len(t), len(tau)))
    out[:, 0] = x0
    w = rng.standard_normal((len(t) - 1, runs, len(tau))) if noise else np.zeros((len(t) - 1, 1, len(tau)))
    for k in range(len(t) - 1):
        out[:, k + 1] = phi[k] * out[:, k] + q[k] * w[k]
    return out


def nav_rate(lat, v_n, v_e, s: Scenario) -> np.ndarray:
    """w_in = w_ie + w_en (..., 3) in NED on the spherical Earth."""
    w, r = s.earth.rate, s.earth.radius_m
    return np.stack([w * np.cos(lat) + v_e / r, -v_n / r, -w * np.sin(lat) - v_e * np.tan(lat) / r], -1)


def true_motion(traj: Trajectory, s: Scenario, u: np.ndarray) -> tuple[np.ndarray, ...]:
    """True latitude, velocity (N, E) and specific force (N, E, D) at fractional sample index
    ``u``: speed, course and the along/cross acceleration interpolated linearly."""
    k = np.clip(np.floor(u).astype(int), 0, len(traj) - 2)
    w = u - k

    def lerp(a):
        return a[k] * (1 - w) + a[k + 1] * w

    speed = np.hypot(traj.v_n, traj.v_e)
    course = np.unwrap(np.arctan2(traj.v_e, traj.v_n))
    c, sn = np.cos(course), np.sin(course)
    along, cross = traj.a_n * c + traj.a_e * sn, -traj.a_n * sn + traj.a_e * c
    lat, v, chi, a_l, a_c = lerp(traj.lat), lerp(speed), lerp(course), lerp(along), lerp(cross)
    c, sn = np.cos(chi), np.sin(chi)
    v_n, v_e = v * c, v * sn
    f_n, f_e = model.specific_force(lat, v_n, v_e, a_l * c - a_c * sn, a_l * sn + a_c * c, s)
    f = np.stack([f_n, f_e, np.full_like(f_n, -s.earth.gravity)], -1)
    return lat, np.stack([v_n, v_e], -1), f


def mechanize(
    s: Scenario, traj: Trajectory, lat0, lon0, v0, C0, instruments: np.ndarray, substeps: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Integrate the INS along the true motion ``traj``.

    ``lat0, lon0`` (runs,), ``v0`` (runs, 2), ``C0`` (runs, 3, 3) initial state; ``instruments``
    (runs, K+1, 10) = (nw_NEZ, sw_NEZ, na_NE, sa_NE) at the trajectory samples, linear in
    between. Returns lat, lon (runs, K+1), v (runs, K+1, 2), C_n^p (runs, K+1, 3, 3).
    """
    dt_all = np.diff(traj.t)
    if not np.allclose(dt_all, dt_all[0], rtol=1e-9):
        raise ValueError("mechanize needs a uniformly sampled trajectory")
    K, r = len(traj) - 1, s.earth.radius_m
    h = dt_all[0] / substeps
    n_half = 2 * substeps * K
    u = np.arange(n_half + 1) / (2 * substeps)
    lat_t, v_t, f_t = true_motion(traj, s, u)
    w_true = nav_rate(lat_t, v_t[:, 0], v_t[:, 1], s)  # (n_half+1, 3)
    wx_true = skew(w_true)
    om = 2 * s.earth.rate

    def rates(lat, v, C, j, instr):
        nw, sw, na, sa = instr[:, 0:3], instr[:, 3:6], instr[:, 6:8], instr[:, 8:10]
        w_cmd = nav_rate(lat, v[:, 0], v[:, 1], s)
        w_ip = w_cmd + nw + sw * w_cmd
        C_dot = C @ wx_true[j] - skew(w_ip) @ C
        f_p = C @ f_t[j]
        f_m = f_p[:, :2] + na + sa * f_p[:, :2]
        om_d = -om * np.sin(lat) - v[:, 1] * np.tan(lat) / r  # down part of 2 w_ie + w_en
        v_dot = np.stack([f_m[:, 0] + om_d * v[:, 1], f_m[:, 1] - om_d * v[:, 0]], -1)
        return v[:, 0] / r, v[:, 1] / (r * np.cos(lat)), v_dot, C_dot

    runs = instruments.shape[0]
    lat = np.broadcast_to(np.asarray(lat0, float), (runs,)).copy()
    lon = np.broadcast_to(np.asarray(lon0, float), (runs,)).copy()
    v = np.broadcast_to(np.asarray(v0, float), (runs, 2)).copy()
    C = np.broadcast_to(np.asarray(C0, float), (runs, 3, 3)).copy()
    out_lat, out_lon = np.empty((runs, K + 1)), np.empty((runs, K + 1))
    out_v, out_C = np.empty((runs, K + 1, 2)), np.empty((runs, K + 1, 3, 3))
    out_lat[:, 0], out_lon[:, 0], out_v[:, 0], out_C[:, 0] = lat, lon, v, C
    for k in range(K):
        m0, m1 = instruments[:, k], instruments[:, k + 1]
        for i in range(substeps):
            j = 2 * (k * substeps + i)
            ins = [m0 + (m1 - m0) * ((i + f) / substeps) for f in (0.0, 0.5, 1.0)]
            k1 = rates(lat, v, C, j, ins[0])
            k2 = rates(lat + h / 2 * k1[0], v + h / 2 * k1[2], C + h / 2 * k1[3], j + 1, ins[1])
            k3 = rates(lat + h / 2 * k2[0], v + h / 2 * k2[2], C + h / 2 * k2[3], j + 1, ins[1])
            k4 = rates(lat + h * k3[0], v + h * k3[2], C + h * k3[3], j + 2, ins[2])
            lat = lat + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            lon = lon + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            v = v + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            C = C + h / 6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3])
        out_lat[:, k + 1], out_lon[:, k + 1], out_v[:, k + 1], out_C[:, k + 1] = lat, lon, v, C
    return out_lat, out_lon, out_v, out_C


def nonlinear_errors(
    s: Scenario, traj: Trajectory, x0: np.ndarray, markov: np.ndarray, substeps: int = 1
) -> np.ndarray:
    """Error states (runs, K+1, 20) of an INS started with errors ``x0[:, :7]`` (runs, 20) and
    flown with Markov states ``markov`` (runs, K+1, 13): dr, dv, eps from the difference of a
    corrupted and a perfect mechanization, the Markov states as given."""
    x0 = np.atleast_2d(np.asarray(x0, float))
    runs, r = markov.shape[0], s.earth.radius_m
    lat0, lon0 = traj.lat[0], traj.lon[0]
    v0 = np.array([traj.v_n[0], traj.v_e[0]])
    instr = markov[..., :10]
    p_lat, p_lon, p_v, p_C = mechanize(s, traj, lat0, lon0, v0, np.eye(3), np.zeros((1,) + instr.shape[1:]), substeps)
    c_lat, c_lon, c_v, c_C = mechanize(
        s, traj,
        lat0 + x0[:, 0] / r, lon0 + x0[:, 1] / (r * np.cos(lat0)), v0 + x0[:, 2:4],
        rotation_exp(-x0[:, 4:7]), instr, substeps,
    )  # fmt: skip
    space = model.state_space(s)
    x = np.empty((runs, len(traj), space.n))
    x[..., 0] = r * (c_lat - p_lat)
    x[..., 1] = r * np.cos(p_lat) * (c_lon - p_lon)
    x[..., 2:4] = c_v - p_v
    x[..., 4:7] = -rotation_log(c_C @ np.swapaxes(p_C, -1, -2))
    x[..., space.markov] = markov
    return x


def sample_nonlinear_errors(
    s: Scenario, traj: Trajectory, runs: int, rng: np.random.Generator, substeps: int = 1
) -> np.ndarray:
    """Nonlinear-INS truth (runs, K+1, 20): initial INS errors and Markov states from P0, the
    Markov states (instruments, baro, range bias) as sampled paths."""
    sig0 = np.sqrt(np.diag(model.initial_covariance(s)))
    x0 = rng.standard_normal((runs, len(sig0))) * sig0
    markov = markov_paths(s, traj.t, runs, rng, x0=x0[:, model.state_space(s).markov])
    return nonlinear_errors(s, traj, x0, markov, substeps)
