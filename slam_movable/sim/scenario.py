"""What happens on each day and in each sequence: parked constellations (occupancy per day, churn
between the sequences of a day), people standing, movers (cars, pedestrians, cyclists) and the ego
routes (01 and 03 in the west part, 05 and 06 starting outside what 01 and 03 cover).

Everything is deterministic from the seed; the plan of all seven sequences is always made (also when
only some are simulated), so a subset gives the same frames as the full set.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from slam_movable import labels as sk
from slam_movable.sim.config import DaySim
from slam_movable.sim.mesh import Mesh, rot_z
from slam_movable.sim.routes import Path, make_path, random_walk, shortest_path
from slam_movable.sim.sensor import moving_label
from slam_movable.sim.vehicles import ObjectModel, bicycle, cyclist, person, random_vehicle
from slam_movable.sim.world import World, rng_for
from slam_movable.types import Box3D


@dataclass
class Placed:
    """A movable object standing still for a whole sequence (parked car, standing person)."""

    track_id: int
    model: ObjectModel
    x: float
    y: float
    z: float
    yaw: float
    slot: int = -1

    def mesh(self) -> Mesh:
        return self.model.mesh.with_inst(self.track_id).placed(self.x, self.y, self.z, self.yaw)

    def box(self, margin: float) -> Box3D:
        return object_box(self.model, self.track_id, self.x, self.y, self.z, self.yaw, False, margin)


@dataclass
class MovingObject:
    """A mover: its model (labels already moving-*) and its path in time."""

    track_id: int
    model: ObjectModel
    path: Path
    t0: float  # path time at sequence time 0

    def pose(self, t: float) -> tuple[float, float, float]:
        xy, h = self.path.at(np.array([t + self.t0]))
        return float(xy[0, 0]), float(xy[0, 1]), float(h[0])


def object_box(
    model: ObjectModel, track_id: int, x: float, y: float, z: float, yaw: float, moving: bool, margin: float
) -> Box3D:
    """World-frame box of a placed model: its mesh bounds grown by ``margin``."""
    lo, hi = model.mesh.bounds()
    c_local = (lo + hi) / 2
    c = rot_z(yaw) @ c_local + np.array([x, y, z])
    label = int(model.label)
    return Box3D(c, hi - lo + 2 * margin, yaw, label, track_id, moving)


@dataclass
class BoxArray:
    """Boxes as arrays: centres (N, 3), sizes (N, 3), yaw (N,), class (N,), track id (N,), moving (N,)."""

    center: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    label: np.ndarray
    track_id: np.ndarray
    moving: np.ndarray

    @staticmethod
    def of(boxes: list[Box3D]) -> BoxArray:
        n = len(boxes)
        return BoxArray(
            np.array([b.center for b in boxes]).reshape(n, 3),
            np.array([b.size for b in boxes]).reshape(n, 3),
            np.array([b.yaw for b in boxes], np.float64),
            np.array([b.label for b in boxes], np.int64),
            np.array([b.track_id for b in boxes], np.int64),
            np.array([b.moving for b in boxes], bool),
        )

    def __len__(self) -> int:
        return len(self.yaw)

    def __add__(self, other: BoxArray) -> BoxArray:
        return BoxArray(
            *(np.concatenate([a, b]) for a, b in zip(self.astuple(), other.astuple(), strict=True))
        )

    def astuple(self) -> tuple[np.ndarray, ...]:
        return (self.center, self.size, self.yaw, self.label, self.track_id, self.moving)

    def transformed(self, T: np.ndarray) -> BoxArray:
        """The boxes in another frame, ``T`` mapping this frame into that one (yaw-only, as Box3D)."""
        c = self.center @ T[:3, :3].T + T[:3, 3]
        return BoxArray(
            c,
            self.size,
            self.yaw + float(np.arctan2(T[1, 0], T[0, 0])),
            self.label,
            self.track_id,
            self.moving,
        )

    def to_list(self) -> list[Box3D]:
        return [
            Box3D(
                self.center[k],
                self.size[k],
                float(self.yaw[k]),
                int(self.label[k]),
                int(self.track_id[k]),
                bool(self.moving[k]),
            )
            for k in range(len(self))
        ]


def _moving_model(model: ObjectModel) -> ObjectModel:
    m = model.mesh
    return ObjectModel(
        model.kind, model.label, Mesh(m.vertices, m.triangles, moving_label(m.sem), m.inst, m.refl)
    )


@dataclass
class SequencePlan:
    name: str
    index: int  # 0-based position in cfg.sim.sequences
    day: DaySim
    frames: int
    route: Path
    parked: list[Placed]
    movers: list[MovingObject]


def _day_of(cfg, day: int):
    for d in cfg.sim.days:
        if d.day == day:
            return d
    from slam_movable.errors import ConfigError

    raise ConfigError(f"configs/sim.yaml: sequence refers to day {day}, which is not in 'days'")


def street_pose(cfg, rng: np.random.Generator, standing: bool) -> tuple[float, float, float] | None:
    """A person's pose under street realism (``cfg.sim.street``): (stride deg, arm swing deg, bag
    probability); None without it (legs and arms straight, no random draw)."""
    st = cfg.sim.street
    if not st.enabled:
        return None
    stride = rng.uniform(*(st.standing_stride_deg if standing else st.stride_deg))
    swing = rng.uniform(0.0, st.arm_swing_deg[0]) if standing else rng.uniform(*st.arm_swing_deg)
    return float(stride), float(swing), st.bag_probability


def people_count(cfg, count: int) -> int:
    """A day's count of pedestrians or standing people, times ``street.people_factor`` under street
    realism."""
    st = cfg.sim.street
    return round(count * st.people_factor) if st.enabled else count


def constellations(world: World, cfg, seed: int) -> dict[str, list[Placed]]:
    """Parked vehicles and standing people of every sequence."""
    out: dict[str, list[Placed]] = {}
    n_slots = len(world.slots)
    for dcfg in cfg.sim.days:
        rng = rng_for(seed, 3, dcfg.day)
        street_rng = rng_for(seed, 21, dcfg.day)  # drawn from only with cfg.sim.street on
        seqs = [s for s in cfg.sim.sequences if s.day == dcfg.day]
        n_occ = round(dcfg.occupancy * n_slots)
        next_id = dcfg.day * 10000 + 1
        parked: dict[int, Placed] = {}

        def park(slot: int, rng: np.random.Generator = rng) -> Placed:
            nonlocal next_id
            s = world.slots[slot]
            model = random_vehicle(rng)
            while model.size[0] > 6.0:  # long trucks do not fit a slot
                model = random_vehicle(rng)
            yaw = s.yaw + (np.pi if rng.random() < 0.3 else 0.0) + np.radians(rng.normal(0, 2.0))
            c, sn = np.cos(s.yaw), np.sin(s.yaw)  # s.yaw points from the slot towards its aisle
            # long vehicles stick out into the aisle, never over the kerb behind the slot
            lon = max(0.0, (model.size[0] - cfg.sim.world.slot_m[1]) / 2 + 0.12) + abs(rng.normal(0, 0.08))
            lat = rng.normal(0, 0.12)
            x, y = s.x + lon * c - lat * sn, s.y + lon * sn + lat * c
            # stand on the highest of the ground under the footprint's corners and centre
            hl, hw = model.size[0] / 2, model.size[1] / 2
            cy_, sy_ = np.cos(yaw), np.sin(yaw)
            u = np.array([hl, hl, -hl, -hl, 0.0])
            v = np.array([hw, -hw, hw, -hw, 0.0])
            z = float(world.height(x + u * cy_ - v * sy_, y + u * sy_ + v * cy_).max())
            p = Placed(next_id, model, x, y, z, yaw, slot)
            next_id += 1
            return p

        for slot in rng.choice(n_slots, size=n_occ, replace=False):
            parked[int(slot)] = park(int(slot))
        for k, seq in enumerate(seqs):
            if k > 0 and dcfg.churn > 0:
                n_churn = round(dcfg.churn * len(parked))
                leave = rng.choice(sorted(parked), size=n_churn, replace=False)
                for slot in leave:
                    del parked[int(slot)]
                free = [i for i in range(n_slots) if i not in parked and i not in set(leave.tolist())]
                for slot in rng.choice(free, size=min(n_churn, len(free)), replace=False):
                    parked[int(slot)] = park(int(slot))
            people = []
            spots = world.day_spots["people"]
            n_standing = people_count(cfg, dcfg.standing_people)
            for i in rng.choice(len(spots), size=min(len(spots), n_standing), replace=False):
                x, y, yaw = spots[int(i)]
                x += rng.uniform(-0.3, 0.3)
                people.append(Placed(next_id, person(rng, street_pose(cfg, street_rng, standing=True)), x, y,
                                     float(world.walk_z(x, y)), yaw))
                next_id += 1
            bikes = world.day_spots["bicycles"]
            for i in rng.choice(len(bikes), size=min(len(bikes), dcfg.bicycles), replace=False):
                x, y, yaw = bikes[int(i)]
                people.append(Placed(next_id, bicycle(rng), x, y, float(world.walk_z(x, y)), yaw))
                next_id += 1
            out[seq.name] = [parked[s] for s in sorted(parked)] + people
    return out


def west_limit(world: World) -> float:
    """East edge (x, m) of the "west" region: the middle cross aisle."""
    return float(world.cross_x[(len(world.cross_x) - 1) // 2])


def ego_routes(world: World, cfg, seed: int) -> dict[str, Path]:
    """Ego path of every sequence (always all of them, in order, so each is fixed by the seed)."""
    rc = cfg.sim.route
    nodes = world.nodes
    inside = np.ones(len(nodes), bool)
    inside[world.outside_nodes] = False
    west = inside & (nodes[:, 0] <= west_limit(world) + 0.1)
    covered: list[np.ndarray] = []  # xy samples of the "west" sequences (01 and 03)
    routes: dict[str, Path] = {}
    used_starts: list[int] = []
    covered_nodes: set[int] = set()
    for k, seq in enumerate(cfg.sim.sequences):
        rng = rng_for(seed, 5, k)
        need = seq.frames / cfg.sensor.rate_hz + 3.0
        allowed = west if seq.region == "west" else inside
        if seq.start == "outside":
            cov = np.vstack(covered) if covered else np.zeros((0, 2))
            cand = [
                i
                for i in range(len(nodes))
                if not cov.size or np.min(np.linalg.norm(cov - nodes[i], axis=1)) > rc.outside_margin_m + 10
            ]
            # the first such sequence comes in from the street (30 m from the gate), the next one
            # starts in the part of the lot that 01 and 03 never saw
            street = [i for i in cand if i in (world.outside_nodes[1], world.outside_nodes[3])]
            lot = [i for i in cand if inside[i] and i not in used_starts]
            pool = street if len(used_starts) % 2 == 0 else lot
            start = int(rng.choice(pool or cand))
            used_starts.append(start)
            # head for the nearest node that 01 / 03 drove through, so that the overlap comes (late)
            targets = sorted(covered_nodes) or list(np.nonzero(west)[0])
            paths = [shortest_path(nodes, world.edges, start, int(g)) for g in targets]
            lengths = [sum(np.hypot(*(nodes[a] - nodes[b])) for a, b in itertools.pairwise(q)) for q in paths]
            prefix = paths[int(np.argmin(lengths))]
        else:
            start = int(rng.choice(np.nonzero(allowed)[0]))
            prefix = None
        length = need * rc.speed_mps[1]
        for _ in range(10):
            walk = random_walk(nodes, world.edges, start, length, rng, allowed, prefix)
            path = make_path(
                nodes[walk],
                rng,
                rc.speed_mps,
                rc.turn_radius_m,
                rc.lateral_accel,
                rc.accel,
                rc.decel,
                rc.keep_right_m,
                rc.stop_probability,
                rc.stop_s,
                start_speed=0.0,
            )
            if path.duration >= need:
                break
            length *= 1.5
            prefix = walk
        routes[seq.name] = path
        if seq.region == "west":
            pts = path.at(np.arange(0, need, 0.5))[0]
            covered.append(pts)
            for i in set(walk):
                if np.min(np.linalg.norm(pts - nodes[i], axis=1)) < 2.0:
                    covered_nodes.add(int(i))
    return routes


def _clear_of(path: Path, t0: float, ego: Path, duration: float, clearance: float) -> bool:
    ts = np.arange(0.0, duration, 0.25)
    a, _ = path.at(ts + t0)
    b, _ = ego.at(ts)
    return bool(np.min(np.linalg.norm(a - b, axis=1)) > clearance)


def movers(world: World, cfg, seed: int, seq_index: int, seq, ego: Path) -> list[MovingObject]:
    """Cars driving the aisles, pedestrians walking to and from the shop, cyclists on the lanes."""
    rc = cfg.sim.route
    day = _day_of(cfg, seq.day)
    rng = rng_for(seed, 4, seq_index)
    duration = seq.frames / cfg.sensor.rate_hz + 1.0
    inside = np.ones(len(world.nodes), bool)
    inside[world.outside_nodes] = False
    out: list[MovingObject] = []
    next_id = 40000 + seq_index * 500

    def add(model: ObjectModel, make, clearance: float) -> None:
        nonlocal next_id
        for _ in range(25):
            path, t0 = make()
            if _clear_of(path, t0, ego, duration, clearance):
                out.append(MovingObject(next_id, _moving_model(model), path, t0))
                next_id += 1
                return

    def drive(speed: tuple[float, float], keep_right: float):
        def make():
            start = int(rng.choice(np.nonzero(inside)[0]))
            walk = random_walk(world.nodes, world.edges, start, (duration + 30) * speed[1], rng, inside)
            p = make_path(
                world.nodes[walk],
                rng,
                speed,
                rc.turn_radius_m,
                rc.lateral_accel,
                rc.accel,
                rc.decel,
                keep_right,
                0.1,
                rc.stop_s,
                start_speed=None,
            )
            return p, float(rng.uniform(0, max(0.1, p.duration - duration)))

        return make

    def walk():
        base = world.walk_paths[int(rng.integers(len(world.walk_paths)))]
        if rng.random() < 0.5:
            base = base[::-1]
        seg = float(np.linalg.norm(base[-1] - base[0]))
        reps = int(np.ceil(duration * rc.walk_speed_mps[1] / max(seg, 1.0))) + 2
        pts = np.vstack([base if k % 2 == 0 else base[::-1] for k in range(reps)])
        pts = pts + rng.normal(0, 0.3, 2)
        p = make_path(pts, rng, rc.walk_speed_mps, 0.5, 1.0, 1.0, 1.0, 0.0, 0.0, (1, 1), start_speed=None)
        return p, float(rng.uniform(0, max(0.1, p.duration - duration)))

    for _ in range(day.moving_cars):
        add(random_vehicle(rng, allow_trailer=False), drive(rc.mover_speed_mps, 1.5), rc.mover_clearance_m)
    street_rng = rng_for(seed, 22, seq_index)  # drawn from only with cfg.sim.street on
    for _ in range(people_count(cfg, day.pedestrians)):
        add(person(rng, street_pose(cfg, street_rng, standing=False)), walk, rc.mover_clearance_m / 2)
    for _ in range(day.cyclists):
        add(cyclist(rng), drive(rc.cycle_speed_mps, 2.0), rc.mover_clearance_m / 2)
    return out


def plan(world: World, cfg, seed: int) -> list[SequencePlan]:
    """Plans of all sequences in ``cfg.sim.sequences``."""
    parked = constellations(world, cfg, seed)
    routes = ego_routes(world, cfg, seed)
    plans = []
    for k, seq in enumerate(cfg.sim.sequences):
        plans.append(
            SequencePlan(
                seq.name,
                k,
                _day_of(cfg, seq.day),
                seq.frames,
                routes[seq.name],
                parked[seq.name],
                movers(world, cfg, seed, k, seq, routes[seq.name]),
            )
        )
    return plans


MOVABLE_SEMS = np.array(sorted(sk.MOVABLE_CLASSES))
