"""The VOR under test as the simulator flies it: its error profile by bearing and the radial a
flight-inspection receiver reads.

This is the one definition of "the true station profile"; the calibration is scored against it.

    error(psi) = alignment + sum_n A_n cos(k_n psi - phi_n) + S sin(m psi)

with psi the true bearing from the station, k_n = 2, 4, 8 (duantal, quadrantal, octantal; a
fourth configured term would be 16), A_n, phi_n from ``station.harmonics_deg`` and
``station.harmonic_phases_deg``, and S, m the scalloping amplitude and cycles. The radial is
magnetic: radial = true bearing - declination (east positive) + error + receiver noise.
"""

from __future__ import annotations

import numpy as np

from vorcal_link.config import Scenario


def harmonic_cycles(count: int) -> np.ndarray:
    """Cycles per circuit of the configured harmonic terms: 2, 4, 8, ... (2^(n+1))."""
    return 2 ** (1 + np.arange(count))


def station_error_deg(bearing_true_rad, s: Scenario) -> np.ndarray:
    """Station bearing error (deg) at true bearing ``bearing_true_rad`` (rad, any shape)."""
    st = s.station
    psi = np.asarray(bearing_true_rad, float)
    err = np.full(psi.shape, st.alignment_deg)
    cycles = harmonic_cycles(len(st.harmonics_deg))
    for k, amp, phase in zip(cycles, st.harmonics_deg, st.harmonic_phases_deg, strict=True):
        err = err + amp * np.cos(k * psi - np.radians(phase))
    return err + st.scalloping_deg * np.sin(st.scalloping_cycles * psi)


def received_radial_deg(bearing_true_rad, s: Scenario, rng: np.random.Generator) -> np.ndarray:
    """Magnetic radial (deg, [0, 360)) the receiver reads at true bearing ``bearing_true_rad``:
    true bearing - declination + station error + N(0, receiver_sigma_deg)."""
    psi = np.asarray(bearing_true_rad, float)
    noise = rng.normal(0.0, s.station.receiver_sigma_deg, psi.shape)
    radial = np.degrees(psi) - s.station.declination_deg + station_error_deg(psi, s) + noise
    return np.mod(radial, 360.0)
