"""Resolver geometry: body angles through the INS attitude give the model's platform angles."""

import numpy as np
import scipy.spatial.transform as sst

from vorcal_link import attitude, geometry, model
from vorcal_link.config import Scenario


def test_euler_dcm_matches_scipy():
    rng = np.random.default_rng(3)
    e = rng.uniform([-1, -0.5, 0], [1, 0.5, 6.28], (10, 3))
    ours = attitude.euler_to_dcm(e[:, 0], e[:, 1], e[:, 2])
    theirs = sst.Rotation.from_euler("ZYX", e[:, ::-1]).as_matrix()
    np.testing.assert_allclose(ours, theirs, atol=1e-12)
    back = np.stack(attitude.dcm_to_euler(ours), axis=-1)
    np.testing.assert_allclose(back, e, atol=1e-12)


def test_resolver_angles_through_misaligned_ins_equal_expected_measurement():
    """Independent route: true LOS -> true body -> resolver angles -> INS attitude -> platform
    angles, against model.expected_measurement for the same error state."""
    s = Scenario()
    st = model.Station.from_scenario(s)
    rng = np.random.default_rng(5)
    for _ in range(20):
        x = np.zeros(model.N)
        x[4:7] = rng.normal(0, [2e-3, 2e-3, 5e-3])
        b = rng.uniform(0, 2 * np.pi)
        lat, lon, alt = geometry.offset_to_geodetic(st.lat, st.lon, st.alt, 1e4 * np.cos(b), 1e4 * np.sin(b), 1200.0)
        los = geometry.ned_offset(lat, lon, alt, st.lat, st.lon, st.alt)
        roll, pitch, yaw = rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1), rng.uniform(0, 6.28)
        baz, bel = attitude.body_angles(los, roll, pitch, yaw)
        C_ins = model._rotate_small(np.broadcast_to(x[4:7], (3, 3)), attitude.euler_to_dcm(roll, pitch, yaw).T).T
        ins = attitude.dcm_to_euler(C_ins)
        paz, pel = attitude.platform_angles(baz, bel, *ins)
        z = model.expected_measurement(x, lat, lon, alt, st)
        assert abs(model.wrap_pi(paz - z[1])) < 1e-9 and abs(pel - z[2]) < 1e-9
