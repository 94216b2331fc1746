"""The opt-in simulator profile "kitti" (docs/simulator.md): the same geometry as the default
simulator, reflectivity calibrated to the real HDL-64E (bright ground, zero returns with range and
on vehicles); the default profile is what the benchmark world was made with."""

from __future__ import annotations

import numpy as np
import pytest

from slam_movable import labels as sk
from slam_movable.config import default_config
from slam_movable.errors import ConfigError
from slam_movable.sim.training_frames import sim_frames
from slam_movable.sim.world import GROUND_SEM


def test_kitti_profile_changes_reflectivity_only() -> None:
    cfg = default_config()
    assert cfg.sim.profile == "default"
    kitti = cfg.replace("sim", profile="kitti")
    item = [(31, "04", 40)]  # a training-side world, a crowded day
    (a,) = sim_frames(cfg, item)
    (b,) = sim_frames(kitti, item)
    assert np.array_equal(a.points[:, :3], b.points[:, :3]) and np.array_equal(a.labels, b.labels)
    sem = sk.semantic(a.labels)
    ground = np.isin(sem, GROUND_SEM)
    movable = sk.is_movable(a.labels)
    rng_m = np.linalg.norm(a.points[:, :3], axis=1)
    # real KITTI ground is bright (median 0.27); the default simulator's is dark
    assert np.median(b.points[ground, 3]) > 2 * np.median(a.points[ground, 3])
    assert 0.2 < np.median(b.points[ground & (rng_m < 20), 3]) < 0.35
    far = rng_m > 45
    assert (b.points[far, 3] == 0).mean() > 0.4 > (a.points[far, 3] == 0).mean()
    near_static = (rng_m < 15) & ~movable
    assert (b.points[near_static, 3] == 0).mean() < 0.12
    assert (b.points[movable, 3] == 0).mean() > 0.1 + (a.points[movable, 3] == 0).mean()


def test_unknown_profile_is_refused() -> None:
    with pytest.raises(ConfigError):
        default_config().replace("sim", profile="carla")
