"""The simulation loop: world -> plans -> per sequence one static scene (world + day things + parked
vehicles), then per frame the ego poses of every column, the movers at the time the beam sweeps over
them, the cast, and the files."""

from __future__ import annotations

import logging
from importlib import metadata
from pathlib import Path

import numpy as np

from slam_movable.config import Config, default_config
from slam_movable.errors import ConfigError, DataError
from slam_movable.geodesy import LocalENU
from slam_movable.sim.gps import consumer_gps, dgps_poses
from slam_movable.sim.mesh import concat
from slam_movable.sim.routes import rotation_rpy, sensor_poses
from slam_movable.sim.scenario import BoxArray, SequencePlan, object_box, plan
from slam_movable.sim.sensor import Lidar, Mover, StaticScene
from slam_movable.sim.world import GROUND_REFL, GROUND_SEM, World, build_world, day_mesh, rng_for
from slam_movable.sim.writer import SequenceWriter, write_manifest
from slam_movable.types import invert

log = logging.getLogger("slam_movable.sim")


def package_version() -> str:
    try:
        return metadata.version("slam-movable")
    except metadata.PackageNotFoundError:
        return "0+unknown"


class SequenceSim:
    """Simulates one planned sequence frame by frame (also used by the benchmark and the tests)."""

    def __init__(self, world: World, p: SequencePlan, cfg: Config, seed: int) -> None:
        self.world, self.plan, self.cfg, self.seed = world, p, cfg, seed
        street = cfg.sim.street
        self.lidar = Lidar(cfg.sensor, cfg.sim.lidar, cfg.sim.kitti if cfg.sim.profile == "kitti" else None,
                           street.foliage_depth_m if street.enabled else 0.0)
        objects = concat([world.static, day_mesh(world, p.day, seed), *[o.mesh() for o in p.parked]])
        self.scene = StaticScene(world.ground, objects, world.ground_code, GROUND_SEM, GROUND_REFL)
        self.margin = cfg.sim.lidar.box_margin_m
        self.parked_boxes = [o.box(self.margin) for o in p.parked]
        self._parked_array = BoxArray.of(self.parked_boxes)
        self.period = cfg.sensor.period_s

    def poses_at(self, t: np.ndarray) -> np.ndarray:
        return sensor_poses(
            self.plan.route, t, self.world.height, self.cfg.sensor.mount_height_m, self.world.attitude_height
        )

    def sweep_poses(self, stamp: float, knots: int = 11) -> np.ndarray:
        """(columns, 4, 4) sensor poses at every column's firing time of the sweep starting at
        ``stamp``: exact at ``knots`` instants, linear in position and roll/pitch/yaw between them (the
        motion is smooth over 0.1 s; the error is far below a millimetre)."""
        tk = stamp + np.linspace(0.0, self.period, knots)
        P = self.poses_at(tk)
        yaw = np.unwrap(np.arctan2(P[:, 1, 0], P[:, 0, 0]))
        pitch = -np.arcsin(np.clip(P[:, 2, 0], -1, 1))
        roll = np.arctan2(P[:, 2, 1], P[:, 2, 2])
        t = stamp + self.lidar.col_times
        out = np.tile(np.eye(4), (len(t), 1, 1))
        out[:, :3, :3] = rotation_rpy(np.interp(t, tk, roll), np.interp(t, tk, pitch), np.interp(t, tk, yaw))
        for k in range(3):
            out[:, k, 3] = np.interp(t, tk, P[:, k, 3])
        out[0] = P[0]
        return out

    def frame(self, i: int, keep_world: bool = False):
        """Cast frame ``i`` (random access): returns (stamp, true pose T_world_sensor at the stamp, scan,
        boxes of every movable object in the sensor frame at the stamp (list of Box3D), movers' boxes
        in the world (list of Box3D))."""
        stamp, T0, scan, boxes, boxes_w = self.frame_arrays(i, keep_world)
        return stamp, T0, scan, boxes.to_list(), boxes_w

    def frame_arrays(self, i: int, keep_world: bool = False):
        """As :meth:`frame`, with the sensor-frame boxes as one :class:`BoxArray` (faster to write)."""
        stamp = i * self.period
        poses = self.sweep_poses(stamp)
        T0 = poses[0]
        T0_inv = invert(T0)
        movers, boxes_w = [], []
        yaw0 = np.arctan2(T0[1, 0], T0[0, 0])
        for m in self.plan.movers:
            # place the mover where it is when the beam sweeps over it
            x, y, _ = m.pose(stamp + self.period / 2)
            az = np.arctan2(y - T0[1, 3], x - T0[0, 3]) - yaw0
            frac = ((np.pi - az) % (2 * np.pi)) / (2 * np.pi)
            x, y, h = m.pose(stamp + frac * self.period)
            z = float(self.world.walk_z(x, y))
            mesh = m.model.mesh.with_inst(m.track_id).placed(x, y, z, h)
            size = m.model.size
            movers.append(Mover(mesh, np.array([x, y]), float(np.hypot(size[0], size[1]) / 2 + 0.1)))
            boxes_w.append(object_box(m.model, m.track_id, x, y, z, h, True, self.margin))
        rng = rng_for(self.seed, 6, self.plan.index, i)
        scan = self.lidar.scan(self.scene, poses, movers, rng, keep_world=keep_world)
        boxes = (self._parked_array + BoxArray.of(boxes_w)).transformed(T0_inv)
        return stamp, T0, scan, boxes, boxes_w


def _gps_lines(sim: SequenceSim, n_frames: int, origin: LocalENU) -> list[str]:
    gcfg = sim.cfg.sim.gps
    rng = rng_for(sim.seed, 7, sim.plan.index)
    duration = n_frames * sim.period

    def truth(t: np.ndarray) -> np.ndarray:
        return sim.poses_at(t)[:, :3, 3]

    track = consumer_gps(truth, duration, gcfg, rng)
    lines = []
    cov = " ".join(f"{v:.4f}" for v in track.covariance.ravel())
    if np.any(track.delivered):
        lat, lon, alt = origin.to_geodetic(track.measured[track.delivered])
        for s, la, lo, al in zip(
            track.stamps[track.delivered],
            np.atleast_1d(lat),
            np.atleast_1d(lon),
            np.atleast_1d(alt),
            strict=True,
        ):
            lines.append(f"{s:.6f} {la:.9f} {lo:.9f} {al:.4f} {cov}")
    return lines


def run_simulation(
    out: Path,
    cfg: Config | None = None,
    seed: int | None = None,
    sequences: list[str] | None = None,
    frames: int | None = None,
    bag: bool = False,
    preview: bool = False,
    progress: bool = True,
) -> Path:
    """See :func:`slam_movable.sim.simulate`."""
    cfg = cfg or default_config()
    sc = cfg.sim
    seed = sc.seed if seed is None else int(seed)
    names = [s.name for s in sc.sequences]
    chosen = names if not sequences else list(sequences)
    unknown = [s for s in chosen if s not in names]
    if unknown:
        raise ConfigError(
            f"unknown sequence(s) {', '.join(unknown)} (configs/sim.yaml has {', '.join(names)})"
        )
    cap = frames if frames is not None else sc.frames
    if cap is not None and cap < 1:
        raise ConfigError(f"--frames must be at least 1, got {cap}")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"{out}: cannot create the output folder ({exc.strerror})") from exc
    origin = LocalENU(sc.origin.lat0, sc.origin.lon0, sc.origin.alt0)
    world = build_world(seed, cfg)
    plans = plan(world, cfg, seed)
    todo = [p for p in plans if p.name in chosen]
    counts = {p.name: min(p.frames, cap) if cap else p.frames for p in todo}
    manifest = {
        "format": "slam-movable-sim",
        "format_version": 1,
        "package_version": package_version(),
        "seed": seed,
        "benchmark": seed == sc.seed,
        "origin": {"lat0": sc.origin.lat0, "lon0": sc.origin.lon0, "alt0": sc.origin.alt0, "frame": "ENU"},
        "world": {
            "bounds_m": list(world.bounds),
            "slots": len(world.slots),
            "lanes_y": world.lanes_y,
            "cross_x": world.cross_x,
        },
        "sequences": [
            {
                "name": p.name,
                "day": p.day.day,
                "date": p.day.date,
                "hour": next(s.hour for s in sc.sequences if s.name == p.name),
                "frames": counts[p.name],
                "planned_frames": p.frames,
                "parked": sum(1 for o in p.parked if o.slot >= 0),
                "occupancy": sum(1 for o in p.parked if o.slot >= 0) / max(1, len(world.slots)),
                "movers": len(p.movers),
            }
            for p in todo
        ],
        "config": {"sim": sc.model_dump(mode="json"), "sensor": cfg.sensor.model_dump(mode="json")},
    }
    write_manifest(out, manifest)
    total = sum(counts.values())
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="scan", desc="simulate", mininterval=1.0)
    dgps_cfg = sc.dgps
    for p in todo:
        sim = SequenceSim(world, p, cfg, seed)
        if bar is not None:
            bar.set_postfix_str(f"seq {p.name}")
        writer = SequenceWriter(out, p.name)
        n = counts[p.name]
        true_poses = []
        for i in range(n):
            stamp, T0, scan, boxes, _ = sim.frame_arrays(i)
            true_poses.append(T0)
            writer.stamps.append(stamp)
            writer.frame_files(i, scan.points, scan.labels, scan.times, scan.rings, boxes)
            if bar is not None:
                bar.update(1)
        writer.poses = list(dgps_poses(np.asarray(true_poses), dgps_cfg, rng_for(seed, 8, p.index)))
        writer.close(_gps_lines(sim, n, origin), (sc.origin.lat0, sc.origin.lon0, sc.origin.alt0))
        if bag:
            from slam_movable.sim.bag import write_bag

            write_bag(writer.dir, out / "bags" / p.name, cfg)
    if bar is not None:
        bar.close()
    if preview:
        from slam_movable.sim.preview import write_previews

        write_previews(out, world, plans, cfg, seed)
    return out
