"""A degenerate scan is a local event: a run of scans the feature path cannot take sends the odometry to
scan-to-map GICP, and once ``cloud.return_after_scans`` scans in a row allow the features again the
feature path takes the run back, re-seeded from the current pose; ``metrics.json`` counts the frames
on each path. Scans ray-cast in the test along a known motion (the ground truth)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scenes.synthetic import parking_lot, render

from slam_movable.config import Config, default_config
from slam_movable.eval.odometry_run import OdometryRun, run_odometry
from slam_movable.eval.run_folder import write_odometry_run
from slam_movable.features.extractor import FeatureExtractor
from slam_movable.odometry import odometry as odometry_module
from slam_movable.odometry.odometry import Odometry, exp_so3_r3, log_so3_r3
from slam_movable.types import Frame, invert, transform_points

STEP = np.array([0.0, 0.0, 0.03, 0.8, 0.0, 0.0])  # per frame: 0.8 m forward, 1.7 deg left
N = 14
DEGENERATE = (5, 6, 7)


def _poses(n: int) -> list[np.ndarray]:
    start = np.eye(4)
    start[:3, 3] = [-15.0, 1.0, 1.73]
    out = [start]
    for _ in range(n - 1):
        out.append(out[-1] @ exp_so3_r3(STEP))
    return out


def wedge(frame: Frame, width_deg: float = 20.0) -> Frame:
    """Only the points within +-width/2 of straight ahead (the rest of the view blocked): organised,
    but ~2 edges and ~1000 planar points, below cloud.min_edges."""
    az = np.degrees(np.arctan2(frame.xyz[:, 1], frame.xyz[:, 0]))
    return frame.select(np.abs(az) < width_deg / 2)


def near(frame: Frame, radius_m: float = 8.0) -> Frame:
    """Only the points within ``radius_m`` (horizontal): 25 of the 64 rows, not organised."""
    return frame.select(np.linalg.norm(frame.xyz[:, :2], axis=1) < radius_m)


class Frames(list):
    """An in-memory data set (what :func:`run_odometry` reads)."""

    kind, path, origin = "synthetic", "in-memory", None

    def info(self):  # pragma: no cover - not read by the odometry loop
        raise NotImplementedError


@pytest.fixture(scope="module")
def cfg() -> Config:
    return default_config()


@pytest.fixture(scope="module")
def frames(cfg: Config) -> list[Frame]:
    scene = parking_lot(seed=5)
    return [render(scene, cfg.sensor, T, seed=i, stamp=0.1 * i, index=i) for i, T in enumerate(_poses(N))]


@pytest.fixture(scope="module")
def clean_run(cfg: Config, frames: list[Frame]) -> OdometryRun:
    """The sequence as rendered, with every GICP entry point of the odometry made to fail: a normal
    sequence must never reach the switch, the return or a rescue."""

    def boom(*args, **kwargs):
        raise AssertionError("a normal scan reached the GICP path")

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(odometry_module, "CloudOdometry", boom)
        mp.setattr(Odometry, "_register_cloud", boom)
        mp.setattr(Odometry, "_maybe_return", boom)
        mp.setattr(Odometry, "_return_to_features", boom)
        return run_odometry(Frames(frames), cfg, show_progress=False)


def _errors(run: OdometryRun) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: position error (m) against the ground truth, and the error of the step into the
    frame (m, translation of est_step^-1 gt_step)."""
    est, gt = run.trajectory.poses, run.groundtruth.poses
    pos = np.linalg.norm(est[:, :3, 3] - gt[:, :3, 3], axis=1)
    step = np.array([0.0] + [np.linalg.norm(log_so3_r3(invert(invert(est[i - 1]) @ est[i])
                                                       @ (invert(gt[i - 1]) @ gt[i]))[3:])
                             for i in range(1, len(est))])
    return pos, step


def test_normal_sequence_never_leaves_the_feature_path(clean_run: OdometryRun, tmp_path: Path) -> None:
    assert clean_run.mode == "features" and clean_run.switch is None and clean_run.rescued == []
    assert clean_run.frames_on_path == {"features": N, "gicp": 0}
    assert clean_run.path_switches == []
    m = write_odometry_run(tmp_path / "run", clean_run, {})
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["frames_on_path"] == m["frames_on_path"]
    assert m["frames_on_path"] == {"features": N, "gicp": 0} and m["path_switches"] == []
    assert on_disk["degenerate_frames"] == clean_run.degenerate_frames == 0  # the lot is never degenerate


@pytest.mark.parametrize(("make", "reason"), [(wedge, "feature set too small"), (near, "rings use")],
                         ids=["few-features", "not-organised"])
def test_a_run_of_degenerate_scans_returns_to_the_features(cfg: Config, frames: list[Frame],
                                                           clean_run: OdometryRun, tmp_path: Path,
                                                           make, reason: str) -> None:
    """Frames 5-7 degenerate: GICP from frame 5; frames 8, 9 and 10 have enough features again
    (return_after_scans = 3), so the feature path takes frame 11 on. The poses after the return are
    as good as the clean run's, and metrics.json counts 8 frames on the features, 6 on GICP."""
    k = cfg.odometry.cloud.return_after_scans
    assert k == 3
    data = Frames(make(f) if f.index in DEGENERATE else f for f in frames)
    run = run_odometry(data, cfg, show_progress=False)
    back = DEGENERATE[-1] + 1 + k  # the first frame on the features again
    assert [(e["frame"], e["to"]) for e in run.path_switches] == [(DEGENERATE[0], "gicp"), (back, "features")]
    assert reason in run.path_switches[0]["reason"]
    assert run.mode == "features" and run.switch == {"frame": DEGENERATE[0],
                                                     "reason": run.path_switches[0]["reason"]}
    assert run.frames_on_path == {"features": N - (back - DEGENERATE[0]), "gicp": back - DEGENERATE[0]}

    pos, step = _errors(run)
    pos_clean, _ = _errors(clean_run)
    assert pos_clean.max() < 0.1  # the clean run itself
    # after the return: each step within 2 cm of the truth, the poses within 3 cm of the clean run's
    assert step[back:].max() < 0.02, step
    assert np.abs(pos[back:] - pos_clean[back:]).max() < 0.03, (pos, pos_clean)
    assert pos.max() < 0.12, pos

    m = write_odometry_run(tmp_path / "run", run, {})
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["frames_on_path"] == run.frames_on_path == m["frames_on_path"]
    assert [e["to"] for e in on_disk["path_switches"]] == ["gicp", "features"]
    assert on_disk["registration"] == "features" and on_disk["switch_to_gicp"]["frame"] == DEGENERATE[0]


def test_one_good_scan_amid_degenerate_ones_does_not_return(cfg: Config, frames: list[Frame]) -> None:
    """Degenerate 3, 4 and 6: frame 5 passes alone and does not bring the features back (the count
    starts again at 6); 7, 8 and 9 do, and the feature path, re-seeded with frame 9 as its previous
    scan, registers 10 and 11."""
    ex, odo = FeatureExtractor(cfg), Odometry(cfg)
    modes = []
    for f in frames[:12]:
        odo.register(ex(odo.deskew(wedge(f) if f.index in (3, 4, 6) else f)))
        modes.append(odo.mode)
        if f.index == 9:
            prev = odo._prev
            assert prev is not None and odo._map is not None
            last = odo._map_frames[-1]
            # the feature path's previous scan is frame 9, its local map built from frames 7-9
            np.testing.assert_allclose(prev.edges, transform_points(invert(odo.pose), last[0]), atol=1e-6,
                                       err_msg="stale seed")
            assert len(odo._map_frames) == 3
    assert modes == ["features"] * 3 + ["gicp"] * 6 + ["features"] * 3
    assert [(e["frame"], e["to"]) for e in odo.switches] == [(3, "gicp"), (10, "features")]
    assert odo.frames_on_path == {"features": 5, "gicp": 7}


def test_gicp_data_stays_on_gicp(cfg: Config, frames: list[Frame]) -> None:
    """Scans that the feature path could take never return with ``cloud.mode: gicp``."""
    cfg = cfg.replace("odometry", cloud={**cfg.odometry.cloud.model_dump(), "mode": "gicp"})
    ex, odo = FeatureExtractor(cfg), Odometry(cfg)
    for f in frames[:5]:
        odo.register(ex(odo.deskew(f)))
    assert odo.mode == "gicp" and odo.frames_on_path == {"features": 0, "gicp": 5}
    assert [e["to"] for e in odo.switches] == ["gicp"]


@pytest.fixture(scope="module")
def corridor(cfg: Config) -> Frames:
    """Two long smooth walls and the ground, driven along x at 0.8 m per frame: nothing fixes the
    motion along the walls."""
    from scenes.synthetic import Box, Scene

    walls = [Box((-300.0, 4.0, 0.0), (300.0, 5.0, 6.0)), Box((-300.0, -5.0, 0.0), (300.0, -4.0, 6.0))]
    scene = Scene(boxes=walls, ground_roughness_m=0.0)
    pose = np.eye(4)
    pose[:3, 3] = [0.0, 0.0, 1.73]
    step = exp_so3_r3(np.array([0.0, 0.0, 0.0, 0.8, 0.0, 0.0]))
    data = Frames()
    for i in range(10):
        f = render(scene, cfg.sensor, pose, seed=i, stamp=0.1 * i, index=i)
        data.append(Frame(f.index, f.stamp, f.points, rings=f.rings, gt_pose=pose.copy(), source="corridor"))
        pose = pose @ step
    return data


def test_a_corridor_counts_degenerate_frames(cfg: Config, corridor: Frames, tmp_path: Path) -> None:
    """Driven along the corridor, the registrations report a degenerate direction and metrics.json
    counts those frames (the parking lot of the clean run counts none)."""
    data = Frames(corridor[:6])
    run = run_odometry(data, cfg, show_progress=False)
    assert run.degenerate_frames is not None and run.degenerate_frames >= 3
    m = write_odometry_run(tmp_path / "run", run, {})
    on_disk = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert on_disk["degenerate_frames"] == m["degenerate_frames"] == run.degenerate_frames


def test_a_degenerate_track_is_not_dragged_by_one_gps_fix(cfg: Config, corridor: Frames) -> None:
    """Along a degenerate direction the registration keeps the constant-velocity prediction, so the
    odometry factor's sigma there is the prediction's error (``registration.degenerate_sigma``), not
    "unconstrained". A consumer-GPS fix 3 m ahead of the truth after eight such frames (the map lost,
    nothing else holding the pose) moves the graph's newest pose by well under a metre; with the 10 m
    of an unconstrained direction it followed the fix (seed 4103, GT-Map 03 / seq 05: 5-20 m swings)."""
    from slam_movable.graph.backend import GraphBackend

    ex, odo = FeatureExtractor(cfg), Odometry(cfg)
    results = [odo.register(ex(odo.deskew(corridor[0])))]
    # the vehicle enters the corridor at its speed: the velocity the frames before would have given
    odo.velocity = invert(corridor[0].gt_pose) @ corridor[1].gt_pose
    results += [odo.register(ex(odo.deskew(f))) for f in corridor[1:9]]
    assert sum(len(r.degenerate_directions) > 0 for r in results[1:]) >= 6
    along = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # x, the corridor's axis, in the body frame
    for r in results[1:]:
        if len(r.degenerate_directions):
            sigma = float(np.sqrt(along @ r.covariance @ along))
            assert sigma <= 1.5 * cfg.odometry.registration.degenerate_sigma

    truth = corridor[8].gt_pose
    graph = GraphBackend(cfg.graph)
    graph.start(corridor[0].gt_pose, np.asarray(cfg.graph.prior.first_sigmas))
    graph.update()
    for r in results[1:]:
        graph.add_odometry(r)
    fix = truth[:3, 3] + np.array([3.0, 0.0, 0.0])
    decision = graph.add_gps(fix, np.diag([4.0, 4.0, 9.0]))  # 2 m consumer GPS, 1.5 sigma off
    assert decision.accepted, decision.reason
    pose = graph.update()
    assert np.linalg.norm(pose[:3, 3] - truth[:3, 3]) < 0.6
