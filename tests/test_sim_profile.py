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


def test_kitti_profile_people_keep_their_returns() -> None:
    """Per object zero returns: a car's share from ``movable_zero_share`` (paint and glass), a
    pedestrian's and a cyclist's from ``person_zero_share`` (cloth: the real pedestrian has 3 %)."""
    from slam_movable.sim.sensor import kitti_reflectivity

    k = default_config().sim.kitti.model_copy(update={"movable_zero_share": (0.6, 0.6),
                                                      "person_zero_share": (0.0, 0.0)})
    n = 4000
    sem = np.repeat(np.array([sk.CAR, sk.PERSON, sk.MOVING_BICYCLIST], np.uint16), n)
    inst = np.repeat(np.array([5, 6, 7], np.uint32), n)
    ref = np.full(3 * n, 0.3, np.float32)
    out = kitti_reflectivity(ref, sem, inst, np.full(3 * n, 5.0), np.random.default_rng(0), k)
    zero = [(out[sem == c] == 0).mean() for c in (sk.CAR, sk.PERSON, sk.MOVING_BICYCLIST)]
    near = k.zero_share_near + (5.0 / k.zero_share_range_m) ** k.zero_share_exponent
    assert abs(zero[0] - (1 - (1 - near) * 0.4)) < 0.03  # the car: its share and the range's
    assert abs(zero[1] - near) < 0.02 and abs(zero[2] - near) < 0.02  # people: the range's only
