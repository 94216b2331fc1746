"""GPS error models: consumer GPS (white + drifting bias, dropouts) and DGPS noise."""

from __future__ import annotations

import numpy as np

from slam_movable.config import default_config
from slam_movable.sim.gps import consumer_gps, dgps_poses

CFG = default_config()


def test_consumer_gps_error_statistics():
    g = CFG.sim.gps
    track = consumer_gps(
        lambda t: np.column_stack([t, 2 * t, np.zeros_like(t)]), 40000.0, g, np.random.default_rng(0)
    )
    err = track.measured - track.truth
    assert len(track.stamps) == int(np.ceil((40000.0 - g.offset_s) * g.rate_hz))
    np.testing.assert_allclose(np.diff(track.stamps), 1.0 / g.rate_hz)
    white = err - track.bias
    np.testing.assert_allclose(white[:, :2].std(axis=0), g.sigma_m, rtol=0.05)
    np.testing.assert_allclose(white[:, 2].std(), g.sigma_up_m, rtol=0.05)
    np.testing.assert_allclose(track.bias[:, :2].std(axis=0), g.bias_sigma_m, rtol=0.2)
    total = np.hypot(g.sigma_m, g.bias_sigma_m)
    np.testing.assert_allclose(err[:, :2].std(axis=0), total, rtol=0.15)
    assert np.all(np.abs(err[:, :2].mean(axis=0)) < 0.5)
    # the bias drifts slowly: neighbouring fixes share it, fixes far apart do not
    b = track.bias[:, 0]
    lag1 = np.corrcoef(b[:-1], b[1:])[0, 1]
    far = np.corrcoef(b[:-2000], b[2000:])[0, 1]
    assert lag1 > 0.95 and abs(far) < 0.2
    missing = 1.0 - track.delivered.mean()
    assert g.dropout < missing < g.dropout + 0.2
    assert np.allclose(track.covariance, np.diag([g.reported_sigma_m**2] * 2 + [g.reported_sigma_up_m**2]))


def test_dgps_noise():
    d = CFG.sim.dgps
    poses = np.tile(np.eye(4), (5000, 1, 1))
    noisy = dgps_poses(poses, d, np.random.default_rng(1))
    np.testing.assert_allclose(noisy[:, :3, 3].std(axis=0), d.position_sigma_m, rtol=0.1)
    angle = np.degrees(np.arccos(np.clip((np.trace(noisy[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert 0.5 * d.rotation_sigma_deg < np.sqrt(np.mean(angle**2) / 3) < 2 * d.rotation_sigma_deg
