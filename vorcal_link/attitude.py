"""Body-frame resolver angles to the INS platform frame.

The resolvers give the laser's line of sight relative to the aircraft body; the INS attitude
rotates it into the platform (indicated local-level) frame. Because the INS attitude carries the
platform misalignment, C_b^p = (I - [eps x]) C_b^n, the result is the true line of sight rotated
by -eps: exactly what :func:`vorcal_link.model.expected_measurement` models.
"""

from __future__ import annotations

import numpy as np


def euler_to_dcm(roll, pitch, yaw) -> np.ndarray:
    """C_b^n (..., 3, 3) for ZYX (yaw, pitch, roll) Euler angles, body FRD to NED."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    return np.stack(
        [
            np.stack([cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy], axis=-1),
            np.stack([cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy], axis=-1),
            np.stack([-sp, sr * cp, cr * cp], axis=-1),
        ],
        axis=-2,
    )


def dcm_to_euler(C: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (rad) of C_b^n; yaw in [0, 2 pi)."""
    roll = np.arctan2(C[..., 2, 1], C[..., 2, 2])
    pitch = -np.arcsin(np.clip(C[..., 2, 0], -1.0, 1.0))
    yaw = np.mod(np.arctan2(C[..., 1, 0], C[..., 0, 0]), 2 * np.pi)
    return roll, pitch, yaw


def direction(azimuth, elevation) -> np.ndarray:
    """Unit vector (..., 3) in a frame whose x-y plane is the reference: elevation positive up
    (towards -z in a z-down frame)."""
    ce = np.cos(elevation)
    return np.stack([ce * np.cos(azimuth), ce * np.sin(azimuth), -np.sin(elevation)], axis=-1)


def angles(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Azimuth (about z, from x towards y) and elevation (positive up) of direction ``u``."""
    return np.arctan2(u[..., 1], u[..., 0]), np.arctan2(-u[..., 2], np.hypot(u[..., 0], u[..., 1]))


def platform_angles(body_az, body_el, roll, pitch, yaw) -> tuple[np.ndarray, np.ndarray]:
    """Line-of-sight azimuth and elevation in the INS platform frame from resolver angles
    (body frame) and the INS-indicated attitude."""
    u_b = direction(body_az, body_el)
    u_p = np.einsum("...ij,...j->...i", euler_to_dcm(roll, pitch, yaw), u_b)
    return angles(u_p)


def body_angles(los_ned: np.ndarray, roll, pitch, yaw) -> tuple[np.ndarray, np.ndarray]:
    """Resolver angles of NED line of sight ``los_ned`` for a body with the given attitude."""
    C = euler_to_dcm(roll, pitch, yaw)
    return angles(np.einsum("...ji,...j->...i", C, los_ned))
