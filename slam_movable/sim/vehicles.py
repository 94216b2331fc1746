"""Movable objects as closed meshes in their own frame (x forward, y left, z up, origin on the ground
under the centre of the footprint): hatchback, sedan, SUV/estate, van, small truck, trailer, person,
cyclist. Vehicles have a body with wheel arches, a cabin (glass) and wheels; sizes vary per object."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slam_movable import labels as sk
from slam_movable.sim.mesh import Mesh, box, concat, cylinder, ellipsoid, extrude_profile, rot_y

VEHICLE_KINDS = ("hatchback", "sedan", "suv", "van", "truck", "trailer")
#: Share of each kind among parked and moving vehicles.
VEHICLE_MIX = {"hatchback": 0.30, "sedan": 0.26, "suv": 0.24, "van": 0.11, "truck": 0.06, "trailer": 0.03}
VEHICLE_CLASS = {
    "hatchback": sk.CAR,
    "sedan": sk.CAR,
    "suv": sk.CAR,
    "van": sk.CAR,
    "truck": sk.TRUCK,
    "trailer": sk.OTHER_VEHICLE,
}

GLASS = 0.08
TYRE = 0.04
PLATE = 0.95
PAINTS = np.array([0.85, 0.75, 0.6, 0.45, 0.3, 0.15, 0.1, 0.55])  # white, silver, ..., black


@dataclass
class ObjectModel:
    """A movable object's mesh in its own frame with its class and kind."""

    kind: str
    label: int  # SemanticKITTI class (static variant; moving objects use labels.MOVING_OF)
    mesh: Mesh

    @property
    def size(self) -> np.ndarray:
        lo, hi = self.mesh.bounds()
        return hi - lo


def _body_profile(
    length: float,
    clearance: float,
    belt: float,
    nose: float,
    tail: float,
    wheels: list[tuple[float, float]],
    n: int = 40,
) -> tuple[np.ndarray, ...]:
    """Lower body side profile: top rises from ``nose`` (front height) to the belt line and falls to
    ``tail`` at the rear; the bottom has arches over the wheels (x, radius)."""
    xs = np.linspace(-length / 2, length / 2, n)
    for xw, rw in wheels:
        xs = np.concatenate([xs, xw + (rw + 0.06) * np.cos(np.linspace(0, np.pi, 9))])
    xs = np.unique(np.clip(xs, -length / 2, length / 2))
    u = (xs + length / 2) / length  # 0 rear .. 1 front
    top = np.where(u > 0.78, belt - (belt - nose) * (np.clip(u - 0.78, 0, None) / 0.22) ** 1.5, belt)
    top = np.where(u < 0.08, belt - (belt - tail) * (np.clip(0.08 - u, 0, None) / 0.08) ** 1.5, top)
    bottom = np.full_like(xs, clearance)
    for xw, rw in wheels:
        ra = rw + 0.06
        d = np.abs(xs - xw)
        arch = rw + np.sqrt(np.clip(ra**2 - d**2, 0, None))
        bottom = np.where(d < ra, np.maximum(bottom, np.minimum(arch, top - 0.12)), bottom)
    return xs, top, bottom


def _cabin(
    x0: float,
    x1: float,
    base: float,
    roof: float,
    rake_front: float,
    rake_rear: float,
    width: float,
    refl: float,
) -> Mesh:
    """Greenhouse from x0 (rear) to x1 (front) on the belt line, roof ``roof`` high."""
    xs = np.array([x0, x0 + rake_rear, x1 - rake_front, x1])
    top = np.array([base + 0.02, roof, roof, base + 0.02])
    return extrude_profile(xs, top, np.full(4, base), width, sk.CAR, refl)


def _wheels(wheels: list[tuple[float, float]], half_track: float) -> list[Mesh]:
    out = []
    for xw, rw in wheels:
        for side in (-1.0, 1.0):
            out.append(cylinder((xw, side * half_track, rw), rw, 0.22, sk.CAR, TYRE, sides=10, axis="y"))
    return out


def vehicle(kind: str, rng: np.random.Generator) -> ObjectModel:
    """A vehicle of ``kind`` with randomised dimensions and paint."""
    paint = float(rng.choice(PAINTS)) + rng.uniform(-0.04, 0.04)
    parts: list[Mesh] = []
    if kind in ("hatchback", "sedan", "suv", "van"):
        L, W, H = {
            "hatchback": (rng.uniform(3.7, 4.2), rng.uniform(1.68, 1.78), rng.uniform(1.42, 1.52)),
            "sedan": (rng.uniform(4.5, 4.95), rng.uniform(1.75, 1.85), rng.uniform(1.40, 1.48)),
            "suv": (rng.uniform(4.4, 4.9), rng.uniform(1.82, 1.95), rng.uniform(1.62, 1.78)),
            "van": (rng.uniform(4.9, 5.4), rng.uniform(1.90, 2.02), rng.uniform(1.95, 2.15)),
        }[kind]
        rw = {"hatchback": 0.31, "sedan": 0.32, "suv": 0.36, "van": 0.34}[kind]
        overhang_f, overhang_r = 0.85 if kind != "van" else 0.7, 0.75
        wheels = [(L / 2 - overhang_f, rw), (-L / 2 + overhang_r, rw)]
        belt = {"hatchback": 0.92, "sedan": 0.9, "suv": 1.05, "van": 1.05}[kind]
        nose = {"hatchback": 0.68, "sedan": 0.66, "suv": 0.82, "van": 0.85}[kind]
        tail = belt - 0.05 if kind != "sedan" else belt
        xs, top, bottom = _body_profile(L, 0.18 if kind != "suv" else 0.22, belt, nose, tail, wheels)
        parts.append(extrude_profile(xs, top, bottom, W, sk.CAR, paint))
        # greenhouse: windshield base, roof, rear end
        if kind == "hatchback":
            x0, x1, rr, rf = -L / 2 + 0.1, L / 2 - 1.2, 0.35, 0.75
        elif kind == "sedan":
            x0, x1, rr, rf = -L / 2 + 0.95, L / 2 - 1.45, 0.55, 0.8
        elif kind == "suv":
            x0, x1, rr, rf = -L / 2 + 0.1, L / 2 - 1.25, 0.2, 0.75
        else:  # van: short hood, tall box
            x0, x1, rr, rf = -L / 2 + 0.05, L / 2 - 0.8, 0.05, 0.55
        parts.append(_cabin(x0, x1, belt, H, rf, rr, W - 0.12, GLASS))
        if kind == "van":  # side panels up to the roof behind the front doors (vans have few windows)
            parts.append(
                box(
                    ((x0 + x1) / 2 - 0.6, 0, (belt + H) / 2 - 0.01),
                    (x1 - x0 - 1.3, W - 0.08, H - belt - 0.04),
                    sk.CAR,
                    paint,
                )
            )
        parts += _wheels(wheels, W / 2 - 0.14)
        # mirrors, retro-reflecting licence plates front and back
        for side in (-1, 1):
            parts.append(
                box((x1 - 0.15, side * (W / 2 + 0.04), belt + 0.12), (0.12, 0.1, 0.12), sk.CAR, paint)
            )
            parts.append(box((side * (L / 2 + 0.005), 0.0, 0.45), (0.02, 0.52, 0.12), sk.CAR, PLATE))
    elif kind == "truck":  # small box truck: cabin + cargo box on a chassis
        L, W = rng.uniform(6.0, 7.5), rng.uniform(2.1, 2.3)
        Hc, Hb = rng.uniform(2.3, 2.6), rng.uniform(2.8, 3.3)
        rw = 0.42
        wheels = [(L / 2 - 1.0, rw), (-L / 2 + 1.4, rw)]
        cab_len = 1.9
        xs, top, bottom = _body_profile(
            cab_len, 0.35, 1.2, 1.05, 1.2, [(wheels[0][0] - (L / 2 - cab_len / 2), rw)]
        )
        parts.append(
            extrude_profile(xs, top, bottom, W, sk.TRUCK, paint).transformed(
                t=np.array([L / 2 - cab_len / 2, 0, 0])
            )
        )
        parts.append(_cabin(L / 2 - cab_len, L / 2 - 0.05, 1.2, Hc, 0.35, 0.0, W - 0.06, GLASS))
        box_len = L - cab_len - 0.15
        parts.append(
            box(
                (-L / 2 + box_len / 2, 0, 0.95 + (Hb - 0.95) / 2),
                (box_len, W + 0.05, Hb - 0.95),
                sk.TRUCK,
                rng.uniform(0.5, 0.9),
            )
        )
        parts.append(box((-L / 2 + box_len / 2, 0, 0.7), (box_len, 0.9, 0.5), sk.TRUCK, 0.1))  # chassis
        parts += _wheels(wheels, W / 2 - 0.18)
        for m in parts:
            m.sem[:] = sk.TRUCK
    elif kind == "trailer":  # car trailer / small caravan box on one axle with a drawbar
        L, W, H = rng.uniform(3.0, 4.2), rng.uniform(1.6, 2.0), rng.uniform(1.2, 2.2)
        rw = 0.3
        parts.append(box((0.2, 0, 0.45 + H / 2), (L - 0.9, W, H), sk.OTHER_VEHICLE, paint))
        parts.append(box((L / 2 - 0.45, 0, 0.5), (0.9, 0.12, 0.1), sk.OTHER_VEHICLE, 0.2))
        parts += _wheels([(0.0, rw)], W / 2 - 0.1)
        for m in parts:
            m.sem[:] = sk.OTHER_VEHICLE
    else:
        raise ValueError(f"unknown vehicle kind '{kind}'")
    return ObjectModel(kind, VEHICLE_CLASS[kind], concat(parts))


def person(rng: np.random.Generator, pose: tuple[float, float, float] | None = None) -> ObjectModel:
    """Pedestrian: legs, torso, arms, head; 1.55-1.95 m tall. ``pose`` (street realism, ``sim.street``):
    (stride, arm swing, bag probability): the legs swing ``stride`` degrees from the vertical each way
    about the hips along the walking direction (x), the arms the other way, maybe a bag or backpack.
    Without it the legs and arms hang straight (the benchmark's people)."""
    s = rng.uniform(1.55, 1.95) / 1.75
    cloth, skin = rng.uniform(0.1, 0.7), 0.45
    torso_refl = rng.uniform(0.1, 0.8)
    if pose is None:
        parts = [
            box((0, 0.1 * s, 0.43 * s), (0.16 * s, 0.13 * s, 0.86 * s), sk.PERSON, cloth),
            box((0.04 * s, -0.1 * s, 0.43 * s), (0.16 * s, 0.13 * s, 0.86 * s), sk.PERSON, cloth),
            box((0, 0, 1.17 * s), (0.24 * s, 0.42 * s, 0.62 * s), sk.PERSON, torso_refl),
            box((0.03 * s, 0.26 * s, 1.13 * s), (0.1 * s, 0.09 * s, 0.58 * s), sk.PERSON, cloth),
            box((-0.03 * s, -0.26 * s, 1.13 * s), (0.1 * s, 0.09 * s, 0.58 * s), sk.PERSON, cloth),
            ellipsoid((0, 0, 1.62 * s), (0.1 * s, 0.09 * s, 0.12 * s), sk.PERSON, skin, rings=4, segments=6),
        ]
        return ObjectModel("person", sk.PERSON, concat(parts))
    stride, swing, bag_p = pose
    a, b = np.radians(stride), np.radians(swing)

    def limb(hip: tuple[float, float, float], size: tuple[float, float, float], angle: float,
             refl: float) -> Mesh:  # hangs from ``hip``, swung by ``angle`` about y (forward: +x)
        m = box((0.0, 0.0, -size[2] / 2), size, sk.PERSON, refl)
        return m.transformed(rot_y(-angle), np.asarray(hip, np.float64))

    lean = rng.uniform(-0.03, 0.03)
    parts = [
        limb((0.0, 0.1 * s, 0.86 * s), (0.16 * s, 0.13 * s, 0.88 * s), a, cloth),
        limb((0.0, -0.1 * s, 0.86 * s), (0.16 * s, 0.13 * s, 0.88 * s), -a, cloth),
        box((lean, 0, 1.17 * s), (0.24 * s, 0.42 * s, 0.62 * s), sk.PERSON, torso_refl),
        limb((lean, 0.26 * s, 1.42 * s), (0.1 * s, 0.09 * s, 0.6 * s), -b, cloth),
        limb((lean, -0.26 * s, 1.42 * s), (0.1 * s, 0.09 * s, 0.6 * s), b, cloth),
        ellipsoid((lean, 0, 1.62 * s), (0.1 * s, 0.09 * s, 0.12 * s), sk.PERSON, skin, rings=4, segments=6),
    ]
    if rng.random() < bag_p:
        if rng.random() < 0.5:  # backpack
            parts.append(box((lean - 0.2 * s, 0, 1.2 * s), (0.18, 0.32, 0.42), sk.PERSON,
                             rng.uniform(0.1, 0.6)))
        else:  # a bag in one hand
            side = 1.0 if rng.random() < 0.5 else -1.0
            size = (rng.uniform(0.3, 0.5), 0.12, rng.uniform(0.25, 0.4))
            parts.append(box((0.0, side * 0.33 * s, 0.62 * s), size, sk.PERSON, rng.uniform(0.1, 0.7)))
    return ObjectModel("person", sk.PERSON, concat(parts))


def _bike_frame(label: int, refl: float, r: float) -> list:
    """Wheels, top tube, seat tube and handlebar of a bicycle (wheel radius ``r`` m), all ``label``."""
    return [
        cylinder((0.52, 0, r), r, 0.04, label, TYRE, sides=12, axis="y"),
        cylinder((-0.52, 0, r), r, 0.04, label, TYRE, sides=12, axis="y"),
        box((0.0, 0, 0.62), (1.0, 0.05, 0.05), label, refl),
        box((0.25, 0, 0.5), (0.05, 0.05, 0.35), label, refl),
        box((0.48, 0, 0.95), (0.05, 0.55, 0.04), label, refl),  # handlebar
    ]


def cyclist(rng: np.random.Generator) -> ObjectModel:
    """Bicycle with rider (all labelled bicyclist, as SemanticKITTI does for ridden bikes)."""
    s = rng.uniform(0.92, 1.08)
    r = 0.34
    frame_refl = rng.uniform(0.2, 0.8)
    parts = [
        *_bike_frame(sk.BICYCLIST, frame_refl, r),
        box((-0.15, 0, 0.9 * s), (0.22, 0.14, 0.42 * s), sk.BICYCLIST, rng.uniform(0.1, 0.6)),  # legs
        box((0.05, 0, 1.3 * s), (0.45 * s, 0.4 * s, 0.22 * s), sk.BICYCLIST, rng.uniform(0.1, 0.8)),
        ellipsoid((0.3 * s, 0, 1.55 * s), (0.11, 0.1, 0.13), sk.BICYCLIST, 0.45, rings=4, segments=6),
    ]
    return ObjectModel("cyclist", sk.BICYCLIST, concat(parts))


def bicycle(rng: np.random.Generator) -> ObjectModel:
    """A parked bicycle (no rider): class bicycle."""
    r = 0.34
    refl = rng.uniform(0.2, 0.8)
    parts = [
        *_bike_frame(sk.BICYCLE, refl, r),
        box((-0.2, 0, 0.85), (0.22, 0.1, 0.05), sk.BICYCLE, 0.1),  # saddle
    ]
    return ObjectModel("bicycle", sk.BICYCLE, concat(parts))


def random_vehicle(rng: np.random.Generator, allow_trailer: bool = True) -> ObjectModel:
    kinds = [k for k in VEHICLE_KINDS if allow_trailer or k != "trailer"]
    p = np.array([VEHICLE_MIX[k] for k in kinds])
    return vehicle(str(rng.choice(kinds, p=p / p.sum())), rng)
