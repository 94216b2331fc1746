"""Training and evaluation frames straight from the simulator: every ``stride``-th sweep of each
sequence of the world of ``seed``, cast in memory (no scan files), so that a training set covers whole
routes of many worlds instead of their first seconds. Uses the simulator's per-frame API
(``SequenceSim.frame``, random access, the same casting ``slam_movable.sim.simulate()`` writes to disk).

The segmentation package never imports the simulator: the tools cast the frames here and hand them to
``segmentation.data.cache_frames`` / ``segmentation.pointdata.cache_point_frames`` (training) and
``segmentation.gap.evaluate_pair`` (the simulator-to-real figures)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING

import numpy as np

from slam_movable.errors import ConfigError
from slam_movable.types import Frame

if TYPE_CHECKING:
    from slam_movable.config import Config
    from slam_movable.sim.scenario import SequencePlan
    from slam_movable.sim.sequence import SequenceSim
    from slam_movable.sim.world import World


def plan_sim_frames(cfg: Config, seeds: Sequence[int], stride: int, per_sequence: int | None = None,
                    sequences: Sequence[str] | None = None) -> list[tuple[int, str, int]]:
    """(seed, sequence, frame index) of the frames to cast: every ``stride``-th frame of each planned
    sequence, at most ``per_sequence`` of them (spread evenly along the route)."""
    out: list[tuple[int, str, int]] = []
    for seed in seeds:
        if int(seed) == cfg.sim.seed:
            raise ConfigError(f"seed {seed} is the benchmark seed (configs/sim.yaml): training never sees "
                              f"the benchmark world")
        for s in cfg.sim.sequences:
            if sequences and s.name not in sequences:
                continue
            picks = np.arange(0, s.frames, max(1, stride))
            if per_sequence is not None and len(picks) > per_sequence:
                picks = picks[np.linspace(0, len(picks) - 1, per_sequence).astype(int)]
            out.extend((int(seed), s.name, int(i)) for i in picks)
    return out


def sim_frames(cfg: Config, items: Sequence[tuple[int, str, int]]) -> Iterator[Frame]:
    """Cast the planned frames (grouped by seed and sequence, in the given order)."""
    from slam_movable.sim.scenario import plan
    from slam_movable.sim.sequence import SequenceSim
    from slam_movable.sim.world import build_world

    cur_seed: int | None = None
    world: World | None = None
    plans: dict[str, SequencePlan] = {}
    sims: dict[str, SequenceSim] = {}
    for seed, name, i in items:
        if seed != cur_seed or world is None:
            world = build_world(seed, cfg)
            plans = {p.name: p for p in plan(world, cfg, seed)}
            sims = {}
            cur_seed = seed
        sim = sims.get(name)
        if sim is None:
            sims.clear()  # one sequence at a time in memory
            sim = sims[name] = SequenceSim(world, plans[name], cfg, seed)
        stamp, _T0, scan, boxes, _ = sim.frame(i)
        yield Frame(i, float(stamp), scan.points, times=scan.times, rings=scan.rings.astype(np.int16),
                    labels=scan.labels, boxes=boxes, source=f"sim seed {seed} seq {name}")


def spread_frames(cfg: Config, seed: int, sequence: str, n: int) -> list[Frame]:
    """``n`` frames spread evenly over the whole route of ``sequence`` of the world ``seed`` (none when
    ``n`` is 0): the held-out simulator frames of the simulator-to-real figures."""
    if n <= 0:
        return []
    items = plan_sim_frames(cfg, [seed], 1, sequences=[sequence])
    picks = [items[i] for i in np.linspace(0, len(items) - 1, n).astype(int)]
    return list(sim_frames(cfg, picks))


def val_split(items: Sequence[tuple[int, str, int]], val_fraction: float) -> list[str]:
    """"train" / "val" per planned frame: the last ``val_fraction`` of each (seed, sequence)'s frames
    validate (a block at the route's end, not frames interleaved with the training ones)."""
    groups: dict[tuple[int, str], list[int]] = {}
    for k, (seed, name, _) in enumerate(items):
        groups.setdefault((seed, name), []).append(k)
    val: set[int] = set()
    for ks in groups.values():
        val.update(ks[len(ks) - round(len(ks) * val_fraction):])
    return ["val" if k in val else "train" for k in range(len(items))]


def split_sim_frames(cfg: Config, items: Sequence[tuple[int, str, int]]
                     ) -> Iterator[tuple[Frame, dict, str]]:
    """The planned frames cast, each with its description (seed, sequence, index) and split
    (:func:`val_split` at ``segmentation.val_fraction``), as the training caches take them."""
    split = val_split(items, cfg.segmentation.val_fraction)
    for k, frame in enumerate(sim_frames(cfg, items)):
        seed, name, i = items[k]
        yield frame, {"seed": seed, "sequence": name, "index": i}, split[k]


def int8_calibration_frames(cfg: Config) -> list[Frame]:
    """The simulator scans int8 inference is calibrated on (segmentation/quantize.py): world
    ``segmentation.int8_calibration_seed`` (a training world, never the benchmark's), sequence 01,
    ``int8_calibration_frames`` scans spread along the route, cast in memory (a few seconds)."""
    seg = cfg.segmentation
    return spread_frames(cfg, seg.int8_calibration_seed, "01", seg.int8_calibration_frames)
