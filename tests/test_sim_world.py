"""Simulator world and plans: determinism, seed variation, occupancy per day, route overlaps."""

from __future__ import annotations

import numpy as np
import pytest

from slam_movable.config import default_config
from slam_movable.sim.scenario import constellations, ego_routes, west_limit
from slam_movable.sim.world import build_world, day_mesh

CFG = default_config()
SEED = CFG.sim.seed


@pytest.fixture(scope="module")
def world():
    return build_world(SEED, CFG)


@pytest.fixture(scope="module")
def routes(world):
    return ego_routes(world, CFG, SEED)


def test_same_seed_same_world_other_seed_other_world(world):
    again = build_world(SEED, CFG)
    assert np.array_equal(world.static.vertices, again.static.vertices)
    assert np.array_equal(world.ground.vertices, again.ground.vertices)
    other = build_world(SEED + 1, CFG)
    slots_a = np.array([(s.x, s.y) for s in world.slots])
    slots_b = np.array([(s.x, s.y) for s in other.slots])
    assert len(slots_a) != len(slots_b) or not np.allclose(slots_a, slots_b)
    assert world.static.vertices.shape != other.static.vertices.shape or not np.allclose(
        world.static.vertices, other.static.vertices
    )
    # placement and routes vary with the seed too
    a = constellations(world, CFG, SEED)["04"]
    b = constellations(other, CFG, SEED + 1)["04"]
    assert [o.slot for o in a] != [o.slot for o in b]
    ra, rb = ego_routes(world, CFG, SEED)["01"], ego_routes(other, CFG, SEED + 1)["01"]
    assert not np.allclose(ra.at(np.arange(0, 20, 1.0))[0], rb.at(np.arange(0, 20, 1.0))[0])


def test_ground_is_not_flat(world):
    x, y = np.meshgrid(np.linspace(-50, 50, 101), np.linspace(-30, 30, 61))
    h = world.height(x, y)
    assert np.ptp(h) > 0.1  # gentle slope and undulations over the lot
    rough = np.diff(world.ground.vertices[:2000, 2])
    assert np.std(rough) > 0.004  # centimetre roughness between neighbouring vertices


def test_occupancy_per_day_and_churn(world):
    parked = constellations(world, CFG, SEED)
    n_slots = len(world.slots)
    day_of = {s.name: s.day for s in CFG.sim.sequences}
    occ = {d.day: d.occupancy for d in CFG.sim.days}
    for name, objs in parked.items():
        cars = [o for o in objs if o.slot >= 0]
        assert abs(len(cars) / n_slots - occ[day_of[name]]) < 0.02, name
        assert len({o.slot for o in cars}) == len(cars)  # one vehicle per slot
    ids = {n: {o.track_id for o in objs if o.slot >= 0} for n, objs in parked.items()}
    assert ids["04"] != ids["05"]  # day 3: cars leave and arrive between sequences
    assert len(ids["04"] & ids["05"]) > 0.6 * len(ids["04"])
    assert not ids["01"] & ids["02"]  # a new day, a new constellation


def test_changeable_static_things_differ_by_day(world):
    d1, d3 = (day_mesh(world, d, SEED) for d in (CFG.sim.days[0], CFG.sim.days[2]))
    assert len(d1) != len(d3) or not np.allclose(d1.vertices, d3.vertices)


def test_route_overlaps_and_speeds(world, routes):
    rc = CFG.sim.route
    rate = CFG.sensor.rate_hz
    seqs = {s.name: s for s in CFG.sim.sequences}
    xy = {n: routes[n].at(np.arange(seqs[n].frames) / rate)[0] for n in routes}
    covered = np.vstack([xy["01"], xy["03"]])
    for n in ("01", "03"):  # west part only
        assert xy[n][:, 0].max() <= west_limit(world) + rc.keep_right_m + 0.5
    for n in ("05", "06"):  # start outside what 01 and 03 cover, come into it later
        d0 = np.min(np.linalg.norm(covered - xy[n][0], axis=1))
        assert d0 > rc.outside_margin_m, (n, d0)
        dmin = [np.min(np.linalg.norm(covered - p, axis=1)) for p in xy[n][::10]]
        assert min(dmin) < 3.0, n
        assert int(np.argmax(np.array(dmin) < 3.0)) * 10 > 100  # late, as in the paper's Table I
    for n in ("02", "04", "07"):
        dmin = min(np.min(np.linalg.norm(covered - p, axis=1)) for p in xy[n][::10])
        assert dmin < 3.0, n
    assert not np.allclose(xy["05"][0], xy["06"][0])
    for n, path in routes.items():
        ts = np.arange(0, seqs[n].frames / rate, 0.1)
        v = path.speed(ts)
        assert v.max() <= rc.speed_mps[1] + 0.3
        assert 300 <= seqs[n].frames <= 700
        assert np.percentile(v[v > 0.5], 50) >= rc.speed_mps[0] - 0.6
        _, h = path.at(ts)
        assert np.ptp(h) > np.radians(60), n  # at least one turn
    all_v = np.concatenate([routes[n].speed(np.arange(5, seqs[n].frames / rate, 0.1)) for n in routes])
    assert (all_v < 0.05).any()  # somebody stops


def test_street_clutter_is_static_and_leaves_the_rest_of_the_world_alone(world):
    """``sim.street`` (training worlds): hedges, walls, fences and small static objects along the
    islands, nothing movable; the world without it is the one built before clutter existed."""
    from collections import Counter

    from slam_movable import labels as sk

    assert not CFG.sim.street.enabled  # the benchmark world has none
    cfg = CFG.replace("sim", street=CFG.sim.street.model_copy(update={"enabled": True}))
    cluttered = build_world(SEED, cfg)
    n = len(world.static.vertices)
    # the clutter is appended: every other static part, the ground and the slots are unchanged
    assert np.array_equal(cluttered.ground.vertices, world.ground.vertices)
    assert [(s.x, s.y) for s in cluttered.slots] == [(s.x, s.y) for s in world.slots]
    assert len(cluttered.static.vertices) > n + 500
    added = Counter(k for k, _ in cluttered.footprints) - Counter(k for k, _ in world.footprints)
    assert {"hedge", "cabinet", "post", "fence", "shrub", "bench", "stand", "small_tree"} <= set(added)
    # nothing else came or went:
    assert set(added) <= {"hedge", "cabinet", "post", "planter", "fence", "shrub", "bench", "stand",
                          "small_tree"}
    assert not Counter(k for k, _ in world.footprints) - Counter(k for k, _ in cluttered.footprints)
    assert not np.isin(cluttered.static.sem, list(sk.MOVABLE_CLASSES)).any()
    # barriers stand on the islands between the slot rows, within reach of the parked cars
    hedges = np.array([fp.mean(axis=0) for k, fp in cluttered.footprints if k == "hedge"])
    slots = np.array([(s.x, s.y) for s in world.slots])
    d = np.linalg.norm(hedges[:, None, :] - slots[None, :, :], axis=2).min(axis=1)
    assert (d < 5.0).all()


def test_street_people_walk_with_a_stride_and_come_in_greater_numbers():
    """Street realism: a walker's legs swing (a KITTI pedestrian box is 0.5-1.2 m long), there are
    ``people_factor`` times as many people, and without it people stand straight as before."""
    from slam_movable.sim.scenario import people_count, street_pose
    from slam_movable.sim.vehicles import person

    rng = np.random.default_rng(5)
    assert street_pose(CFG, rng, standing=False) is None
    straight = person(np.random.default_rng(5))
    walking = person(np.random.default_rng(5), (25.0, 20.0, 0.0))
    assert straight.size[0] < 0.3 < 0.7 < walking.size[0]  # along the walking direction
    assert abs(walking.size[2] - straight.size[2]) < 0.15  # about as tall
    cfg = CFG.replace("sim", street=CFG.sim.street.model_copy(update={"enabled": True}))
    stride, _, _ = street_pose(cfg, rng, standing=False)
    assert cfg.sim.street.stride_deg[0] <= stride <= cfg.sim.street.stride_deg[1]
    day = CFG.sim.days[-1]
    assert people_count(CFG, day.pedestrians) == day.pedestrians
    assert people_count(CFG, day.standing_people) == day.standing_people
    more = people_count(cfg, day.pedestrians)
    assert more == round(day.pedestrians * cfg.sim.street.people_factor) > day.pedestrians


def test_street_shrubs_are_loose_clumps_of_vegetation():
    """A shrub is 4-9 leaf blobs (and maybe a woody stem) standing on the island top, no wider than
    its configured size, around the spot it was put on."""
    from slam_movable import labels as sk
    from slam_movable.sim.world import _Builder, _shrub

    cc = CFG.sim.street
    b = _Builder(lambda x, y: 0.0)
    _shrub(b, cc, np.random.default_rng(3), 10.0, 5.0, 0.2)
    assert 4 <= sum(1 for m in b.parts if (m.sem == sk.VEGETATION).all()) <= 9
    lo = np.min([m.bounds()[0] for m in b.parts], axis=0)
    hi = np.max([m.bounds()[1] for m in b.parts], axis=0)
    assert lo[2] > 0.2 - 0.1 and (hi[:2] - lo[:2]).max() < cc.shrub_size_m[1] + 0.3
    assert np.hypot((lo[0] + hi[0]) / 2 - 10.0, (lo[1] + hi[1]) / 2 - 5.0) < 0.6


def test_foliage_depth_spreads_vegetation_returns_only():
    """``sim.street.foliage_depth_m``: returns from leaves lie behind the surface the ray hits (mean
    about the depth), every other return is unchanged; depth 0 draws nothing (the default simulator)."""
    from slam_movable import labels as sk
    from slam_movable.sim.mesh import box, concat
    from slam_movable.sim.sensor import Lidar, StaticScene

    ground = box((0, 0, -2.5), (200, 200, 1.0), sk.ROAD, 0.1)
    wall = box((10.0, -5.0, 0.0), (0.2, 6.0, 4.0), sk.BUILDING, 0.4)
    hedge = box((10.0, 5.0, 0.0), (0.2, 6.0, 4.0), sk.VEGETATION, 0.4)
    objects = concat([wall, hedge])
    scene = StaticScene(ground, objects, lambda x, y: np.zeros(len(x), np.int64), np.array([sk.ROAD]),
                        np.array([0.1], np.float32))
    poses = np.tile(np.eye(4), (CFG.sensor.columns, 1, 1))
    scans = [Lidar(CFG.sensor, CFG.sim.lidar, None, d).scan(scene, poses, [], np.random.default_rng(1))
             for d in (0.0, 0.3)]
    for s in scans:
        sem = sk.semantic(s.labels)
        x = s.points[:, 0]
        wall_x, leaf_x = x[sem == sk.BUILDING], x[sem == sk.VEGETATION]
        assert len(wall_x) > 100 and len(leaf_x) > 100
    (a, b) = scans
    wall0 = a.points[sk.semantic(a.labels) == sk.BUILDING, 0]
    wall1 = b.points[sk.semantic(b.labels) == sk.BUILDING, 0]
    assert abs(np.median(wall1) - np.median(wall0)) < 0.02  # hard surfaces stay where they are
    leaf0 = a.points[sk.semantic(a.labels) == sk.VEGETATION]
    leaf1 = b.points[sk.semantic(b.labels) == sk.VEGETATION]
    r0, r1 = np.linalg.norm(leaf0[:, :3], axis=1), np.linalg.norm(leaf1[:, :3], axis=1)
    assert 0.15 < np.mean(r1) - np.mean(r0) < 0.45
    assert np.std(leaf1[:, 0]) > 3 * np.std(leaf0[:, 0])  # spread in depth, not shifted
