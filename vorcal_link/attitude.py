"""Body-frame resolver angles to the INS platform frame.

The resolvers give the laser's line of sight relative to the aircraft body; the INS attitude
rotates it into the platform (indicated local-level) frame. Because the INS attitude carries the
platform misalignment, C_b^p = (I - [eps x]) C_b^n, the result is the true line of sight rotated
by -eps: exactly what :func:`vorcal_link.model.expected_measurement` models.

Frames: body x forward, y right, z down; attitude by ZYX Euler angles (yaw, pitch, roll),
C_b^n = Rz(yaw) Ry(pitch) Rx(roll). Azimuth is about z from x towards y; elevation is positive
up (towards -z).
"""

from __future__ import annotations

import numpy as np


def euler_to_dcm(roll, pitch, yaw) -> np.ndarray:
    """C_b^n (..., 3, 3) = Rz(yaw) Ry(pitch) Rx(roll): body FRD to NED."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, float) for a in (roll, pitch, yaw)))
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    C = np.empty(roll.shape + (3, 3))
    C[..., 0, 0], C[..., 0, 1], C[..., 0, 2] = cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy
    C[..., 1, 0], C[..., 1, 1], C[..., 1, 2] = cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy
    C[..., 2, 0], C[..., 2, 1], C[..., 2, 2] = -sp, sr * cp, cr * cp
    return C


def dcm_to_euler(C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (rad) of a body-to-level DCM; yaw in [0, 2 pi)."""
    roll = np.arctan2(C[..., 2, 1], C[..., 2, 2])
    pitch = -np.arcsin(np.clip(C[..., 2, 0], -1.0, 1.0))
    yaw = np.mod(np.arctan2(C[..., 1, 0], C[..., 0, 0]), 2 * np.pi)
    return roll, pitch, yaw


def direction(azimuth, elevation) -> np.ndarray:
    """Unit vector (..., 3) at ``azimuth`` (from x towards y) and ``elevation`` (up = -z)."""
    azimuth, elevation = np.broadcast_arrays(np.asarray(azimuth, float), np.asarray(elevation, float))
    ce = np.cos(elevation)
    return np.stack([ce * np.cos(azimuth), ce * np.sin(azimuth), -np.sin(elevation)], axis=-1)


def angles(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth and elevation (positive up) of direction ``u`` (..., 3) in a z-down frame."""
    return np.arctan2(u[..., 1], u[..., 0]), np.arctan2(-u[..., 2], np.hypot(u[..., 0], u[..., 1]))


def platform_angles(body_az, body_el, ins_roll, ins_pitch, ins_yaw) -> tuple[np.ndarray, np.ndarray]:
    """Line of sight in the INS-indicated level frame from resolver (body) angles.

    u_p = C_b^p u_b with C_b^p the DCM of the INS Euler angles. Since C_b^p = exp(-[eps x]) C_b^n,
    u_p = exp(-[eps x]) u_n: the true line of sight seen by the misaligned platform, which is
    what the error model's h(x) predicts.
    """
    u_b = direction(body_az, body_el)
    u_p = np.einsum("...ij,...j->...i", euler_to_dcm(ins_roll, ins_pitch, ins_yaw), u_b)
    return angles(u_p)


def platform_jacobian(body_az, body_el, ins_roll, ins_pitch, ins_yaw) -> np.ndarray:
    """J (..., 2, 2) = d(az_p, el_p) / d(az_b, el_b) of :func:`platform_angles` at a shot.

    The resolver noise is white in the body angles, so the platform angles the filter fuses
    carry J R_b J^T. By the chain rule through u_p = C u_b:

        du_b/d(az_b, el_b) = [(-ce sa, ce ca, 0), (-se ca, -se sa, -ce)]   (columns; c, s of az_b, el_b)
        d az_p = (u_N du_E - u_E du_N) / h^2,   h = hypot(u_N, u_E)
        d el_p = (u_D (u_N du_N + u_E du_E) / h - h du_D) / |u|^2

    (|u| = 1 here; the az row is singular only straight up or down, where azimuth is undefined.)
    """
    az, el = np.broadcast_arrays(np.asarray(body_az, float), np.asarray(body_el, float))
    ca, sa, ce, se = np.cos(az), np.sin(az), np.cos(el), np.sin(el)
    B = np.zeros(az.shape + (3, 2))  # du_b / d(az_b, el_b)
    B[..., 0, 0], B[..., 1, 0] = -ce * sa, ce * ca
    B[..., 0, 1], B[..., 1, 1], B[..., 2, 1] = -se * ca, -se * sa, -ce
    C = euler_to_dcm(ins_roll, ins_pitch, ins_yaw)
    u = np.einsum("...ij,...j->...i", C, direction(az, el))
    un, ue, ud = u[..., 0], u[..., 1], u[..., 2]
    h2 = un**2 + ue**2
    h = np.sqrt(h2)
    n2 = h2 + ud**2
    A = np.zeros(u.shape[:-1] + (2, 3))  # d(az_p, el_p) / du_p
    A[..., 0, 0], A[..., 0, 1] = -ue / h2, un / h2
    A[..., 1, 0], A[..., 1, 1], A[..., 1, 2] = ud * un / (h * n2), ud * ue / (h * n2), -h / n2
    return A @ C @ B


def body_angles(u_ned: np.ndarray, roll, pitch, yaw) -> tuple[np.ndarray, np.ndarray]:
    """Resolver azimuth/elevation of NED direction ``u_ned`` for a body at (roll, pitch, yaw):
    u_b = (C_b^n)^T u_n."""
    C = euler_to_dcm(roll, pitch, yaw)
    return angles(np.einsum("...ji,...j->...i", C, u_ned))
