"""A flown trajectory as time series: what the error model needs from the aircraft's motion.

The simulator makes these; the gateway builds one from the INS messages it receives. The error
model only reads latitude, velocity and specific force, so a trajectory carries just that plus
what the geometry and the body-frame sensors need.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from . import geometry
from .model import Station


@dataclass
class Trajectory:
    t: np.ndarray  # s
    lat: np.ndarray  # rad
    lon: np.ndarray  # rad
    alt: np.ndarray  # m, ellipsoidal
    v_n: np.ndarray  # m/s
    v_e: np.ndarray
    a_n: np.ndarray  # m/s^2, kinematic acceleration
    a_e: np.ndarray
    heading: np.ndarray  # rad, true, of the body x-axis
    roll: np.ndarray  # rad, bank of a coordinated turn

    def __len__(self) -> int:
        return len(self.t)

    def bearing_from(self, station: Station) -> tuple[np.ndarray, np.ndarray]:
        """True bearing (rad) and horizontal range (m) of the aircraft from the station."""
        return geometry.bearing_and_distance(
            station.lat, station.lon, station.alt, self.lat, self.lon, self.alt
        )

    def take(self, index) -> Trajectory:
        return Trajectory(**{f.name: getattr(self, f.name)[index] for f in fields(self)})
