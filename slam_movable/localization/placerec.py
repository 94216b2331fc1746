"""Place recognition for a start without GPS: Scan Context (Kim & Kim, IROS 2018) with its ring key.

A scan (sensor frame, non-ground features) becomes a ``rings x sectors`` polar grid holding the
maximum point height per cell (``configs/localization.yaml: placerec``). The ring key (mean of each
ring) does not change with the heading: a k-d tree over the map keyframes' ring keys is the fast first
pass; the candidates it returns are compared by the column-shifted cosine distance, whose best shift
is the heading of the scan relative to the keyframe. Each candidate is a pose hypothesis (keyframe
pose turned by that heading) that the ICP and the ambiguity check of
:mod:`slam_movable.localization.hypotheses` verify. Descriptors are stored per keyframe in the map
store (``descriptors`` table, kind ``scancontext``) and computed on load for older maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from slam_movable.localization.config import PlaceRecParams
from slam_movable.types import make_pose

KIND = "scancontext"


def scan_context(xyz: np.ndarray, p: PlaceRecParams, height_offset_m: float) -> np.ndarray:
    """(rings, sectors) float32: max of (z + ``height_offset_m``, the sensor's mount height: height
    above the ground) per polar cell within ``max_range_m`` (0 where empty). Sector 0 starts at
    azimuth -180 deg, counter-clockwise."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    xyz = xyz[np.all(np.isfinite(xyz), axis=1)]
    desc = np.zeros((p.rings, p.sectors), dtype=np.float32)
    if len(xyz) == 0:
        return desc
    r = np.hypot(xyz[:, 0], xyz[:, 1])
    keep = (r < p.max_range_m) & (r > 0.5)
    xyz, r = xyz[keep], r[keep]
    ring = np.minimum((r / p.max_range_m * p.rings).astype(np.int64), p.rings - 1)
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    sector = np.minimum(((az + np.pi) / (2 * np.pi) * p.sectors).astype(np.int64), p.sectors - 1)
    h = np.maximum(xyz[:, 2] + height_offset_m, 0.0).astype(np.float32)
    np.maximum.at(desc, (ring, sector), h)
    return desc


def ring_key(desc: np.ndarray) -> np.ndarray:
    return desc.mean(axis=1)


def shifted_distance(query: np.ndarray, cand: np.ndarray) -> tuple[float, int]:
    """(min over column shifts s of the Scan Context distance, best s): ``query[:, j]`` is compared with
    ``cand[:, j + s]``; the distance is 1 - mean cosine similarity over the columns non-empty in both."""
    S = query.shape[1]
    qn = np.linalg.norm(query, axis=0)
    best, best_s = np.inf, 0
    for s in range(S):
        c = np.roll(cand, -s, axis=1)
        cn = np.linalg.norm(c, axis=0)
        both = (qn > 0) & (cn > 0)
        if not both.any():
            continue
        sim = (query[:, both] * c[:, both]).sum(axis=0) / (qn[both] * cn[both])
        d = 1.0 - float(sim.mean())
        if d < best:
            best, best_s = d, s
    return float(best), int(best_s)


@dataclass
class Candidate:
    """A map keyframe (position ``index`` in :attr:`PlaceRecognizer.poses`) the scan resembles, with
    the descriptor ``distance`` and the scan's heading ``yaw_deg`` relative to that keyframe."""

    index: int
    distance: float
    yaw_deg: float
    T: np.ndarray  # the hypothesis: keyframe pose turned by yaw_deg


class PlaceRecognizer:
    """Scan Context database over map keyframes: ``descriptors`` (K, rings, sectors), ``poses`` (K, 4, 4)."""

    def __init__(self, descriptors: np.ndarray, poses: np.ndarray, p: PlaceRecParams, height_offset_m: float):
        self.p = p
        self.height_offset_m = height_offset_m
        self.desc = np.asarray(descriptors, dtype=np.float32).reshape(-1, p.rings, p.sectors)
        self.poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
        keys = np.array([ring_key(d) for d in self.desc]) if len(self.desc) else np.zeros((0, p.rings))
        self.tree = cKDTree(keys) if len(keys) else None

    def __len__(self) -> int:
        return len(self.desc)

    def query(self, xyz: np.ndarray) -> list[Candidate]:
        """Candidates for the scan ``xyz`` (sensor frame), best first: the ``ring_candidates`` nearest ring
        keys, re-ranked by the shifted distance, those below ``max_distance``, at most ``candidates``."""
        if self.tree is None:
            return []
        q = scan_context(xyz, self.p, self.height_offset_m)
        if not q.any():
            return []
        k = min(self.p.ring_candidates, len(self.desc))
        _, idx = self.tree.query(ring_key(q), k=k)
        out = []
        for i in np.atleast_1d(idx):
            d, s = shifted_distance(q, self.desc[int(i)])
            if d <= self.p.max_distance:
                yaw = s * 360.0 / self.p.sectors
                a = np.radians(yaw)
                R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
                out.append(Candidate(int(i), d, yaw, self.poses[int(i)] @ make_pose(R)))
        out.sort(key=lambda c: c.distance)
        return out[: self.p.candidates]


def keyframe_descriptors(clouds: dict[str, np.ndarray], p: PlaceRecParams, height_offset_m: float
                         ) -> dict[str, np.ndarray]:
    """What a map keyframe stores (``MapStore`` ``descriptors``): the Scan Context of its edge and
    surface clouds (sensor frame), the points :class:`PriorMap` loads and computes it from otherwise."""
    pts = [np.asarray(clouds[k]) for k in ("edge", "surface") if k in clouds and len(clouds[k])]
    xyz = np.vstack(pts) if pts else np.zeros((0, 3))
    return {KIND: scan_context(xyz, p, height_offset_m)}


def recognizer_for(prior_map, p: PlaceRecParams, height_offset_m: float) -> PlaceRecognizer:
    """The Scan Context database of ``prior_map``'s keyframes: the stored descriptors, computed on load
    for keyframes (an older map) that have none or one of another shape."""
    desc = []
    for i, local in enumerate(prior_map.local_clouds):
        d = prior_map.stored_descriptors.get(i)
        if d is None or d.shape != (p.rings, p.sectors):
            d = scan_context(local, p, height_offset_m)
        desc.append(d)
    poses = np.array([k.pose for k in prior_map.keyframes])
    return PlaceRecognizer(np.array(desc), poses, p, height_offset_m)
