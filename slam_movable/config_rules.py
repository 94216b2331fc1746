"""Physical ranges of config values: one declarative table, checked after the schema on every load.

:data:`RULES` maps key patterns (``fnmatch`` on the dotted key, list items of mappings without their
index: ``sim.days.occupancy``) to a :class:`Range`; the first matching pattern wins, so explicit keys
come before the suffix rules (``*_m`` a size, ``*sigma*`` a standard deviation, ``*probability`` a
probability, ...). A list of numbers is checked element by element. Integers that no pattern names are
counts (>= 1). :data:`ORDERED` lists pairs that must not decrease (a minimum and its maximum). A
value out of range is a :class:`~slam_movable.errors.ConfigError` naming the file and the key.

A float key that no rule names fails the test ``tests/test_config_ranges.py``: a new tunable gets its
range here when it is added.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Any

from slam_movable.errors import ConfigError


@dataclass(frozen=True)
class Range:
    """``lo <= value <= hi`` (``lo_open`` / ``hi_open``: strict); ``integer``: a whole number;
    ``pair``: a [min, max] list whose first value is not above the second; ``what`` names the kind of
    quantity in the error message."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False
    what: str = ""
    pair: bool = False

    def problem(self, v: float) -> str | None:
        if not math.isfinite(v):
            return "must be a finite number"
        low = v <= self.lo if self.lo_open else v < self.lo
        high = v >= self.hi if self.hi_open else v > self.hi
        if not (low or high):
            return None
        if self.hi == math.inf:
            bound = f"> {self.lo:g}" if self.lo_open else f">= {self.lo:g}"
        else:
            bound = (f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}"
                     f"{')' if self.hi_open else ']'}")
        return f"must be {bound}" + (f" ({self.what})" if self.what else "")

    def as_pair(self) -> Range:
        return Range(self.lo, self.hi, self.lo_open, self.hi_open, self.what, pair=True)


POSITIVE = Range(0.0, lo_open=True, what="a size, distance, time or rate")
SIGMA = Range(0.0, lo_open=True, what="a standard deviation")
NONNEG = Range(0.0, what="0 or more")
VOXEL = Range(0.0, what="a voxel size; 0 keeps every point")
UNIT = Range(0.0, 1.0, what="a probability or fraction")
COUNT = Range(1.0, what="a count")
COUNT0 = Range(0.0, what="a count, 0 or more")
SIGNED = Range(what="any finite value")
SIGNED_ANGLE = Range(-180.0, 180.0, what="an angle in degrees")
ELEVATION = Range(-90.0, 90.0, what="an elevation angle in degrees")

#: (pattern, range), first match wins. Explicit keys first, then name rules, then suffix rules.
RULES: tuple[tuple[str, Range], ...] = (
    # ---- signed or bounded quantities, named one by one
    ("features.ground.sensor_mount_angle_deg", SIGNED_ANGLE),
    ("sensor.upper_block_deg", ELEVATION),
    ("sensor.lower_block_deg", ELEVATION),
    ("sensor.models.*_block_deg", ELEVATION),
    ("sensor.gps.altitude_m", SIGNED.as_pair()),  # metres above the WGS84 ellipsoid, [lowest, highest]
    ("sensor.rings_from_order.min_share", UNIT),  # the fewest laser turns accepted, a share of n_lasers
    ("graph.height.ground_quantile", UNIT),  # the quantile of a ground cell's points taken as its ground
    ("sensor.rings_from_order.jitter_deg", Range(0.0, 90.0, lo_open=True, what="an azimuth step in degrees")),
    ("sensor.rings_from_order.jump_deg", Range(0.0, 10.0, lo_open=True, what="an elevation step in degrees")),
    ("odometry.cloud.min_on_table", UNIT),  # share of points on a laser elevation
    ("odometry.cloud.min_row_continuity", UNIT),  # share of row-continuous neighbours
    ("localization.reloc.refine_yaw_deg", SIGNED_ANGLE),
    ("sim.origin.lat0", Range(-90.0, 90.0, what="a latitude in degrees")),
    ("sim.origin.lon0", Range(-180.0, 180.0, what="a longitude in degrees")),
    ("sim.origin.alt0", SIGNED),
    ("sim.gps.offset_s", SIGNED),  # GPS stamps may lead or lag the frames
    ("sim.sequences.hour", Range(0.0, 24.0, hi_open=True, what="an hour of the day")),
    ("paper.training.adam_betas", Range(0.0, 1.0, hi_open=True, what="an Adam beta")),
    ("mapping.zlib_level", Range(0.0, 9.0, what="a zlib level")),
    ("paper.fusion.cluster_threshold", UNIT),
    ("segmentation.candidate_score", UNIT),
    ("segmentation.geometry_candidate_score", UNIT),
    ("segmentation.no_reflectivity_share", UNIT),
    ("segmentation.reflectivity_domain", UNIT.as_pair()),  # a scan's median reflectivity, [0, 1]
    ("segmentation.ring_fallback_max_outside", UNIT),
    ("segmentation.ringless_emitter_height_m", SIGNED.as_pair()),  # metres above the points' origin
    ("sim.lidar.incidence_floor", UNIT),
    ("sim.world.slope_max", NONNEG),
    ("sim.world.size_m", POSITIVE),
    ("sim.world.roughness_m", NONNEG),  # 0: a flat world
    ("sim.world.relief_m", NONNEG),
    ("sim.world.drain_depth_m", NONNEG),
    ("sim.world.kerb_m", NONNEG),
    ("paper.fusion.*_weight", NONNEG),
    ("paper.training.loss_lambda", NONNEG),
    ("localization.reloc.refine_above", NONNEG),  # a fitness (m^2); 0 refines every match
    ("graph.height.sigma_per_m", NONNEG),
    ("graph.height.ground_band_slope", NONNEG),  # a grade (m per m)
    ("execution.cpus_per_task.*", POSITIVE),  # Ray CPUs per task (fractions allowed)
    ("localization.hypotheses.seed_rings_m", NONNEG),  # ring radii; 0 is the fix itself
    ("localization.hypotheses.*_ratio", Range(1.0, what="a ratio of fitness scores, 1 or more")),
    ("*gps_gate", POSITIVE),  # a chi2 gate
    ("*gps_margin", POSITIVE),  # a chi2 difference
    ("localization.placerec.max_distance", UNIT),  # Scan Context distance, in [0, 1]
    # ---- training augmentation (configs/segmentation.yaml augment): [min, max] draws
    ("segmentation.augment.*probability", UNIT),
    ("segmentation.real_finetune.real_share", Range(0.0, 1.0, lo_open=True, hi_open=True,
                                                    what="a share of every batch, in (0, 1)")),
    ("segmentation.real_finetune.*probability", UNIT),
    ("segmentation.augment.sensor_height_m", SIGNED.as_pair()),
    ("segmentation.augment.pitch_deg", SIGNED_ANGLE.as_pair()),
    ("segmentation.augment.roll_deg", SIGNED_ANGLE.as_pair()),
    ("segmentation.augment.fov_center_deg", SIGNED_ANGLE.as_pair()),
    ("segmentation.augment.fov_min_elevation_deg", ELEVATION.as_pair()),
    ("segmentation.augment.fov_half_deg", POSITIVE.as_pair()),
    ("segmentation.augment.small_object_extent_m", POSITIVE),
    ("segmentation.augment.static_patch_m", POSITIVE),
    ("segmentation.fv_column_offset", UNIT),  # a fraction of a column
    ("segmentation.augment.ringless_elevation_jitter_deg", NONNEG.as_pair()),  # a 1-sigma angle
    ("segmentation.augment.ringless_vertical_offset_m", NONNEG.as_pair()),  # a 1-sigma height
    ("segmentation.small_object_weight", POSITIVE),  # a loss weight: 1 = as any movable pixel
    ("segmentation.augment.range_noise_m", NONNEG.as_pair()),
    ("segmentation.augment.drop_points", UNIT.as_pair()),
    ("segmentation.augment.resize_scale", POSITIVE.as_pair()),
    ("segmentation.augment.reflectivity_offset", SIGNED.as_pair()),
    ("segmentation.augment.reflectivity_*_share", UNIT.as_pair()),
    ("segmentation.augment.reflectivity_*", NONNEG.as_pair()),
    ("sim.kitti.zero_share_range_m", POSITIVE),
    ("sim.kitti.zero_share_exponent", POSITIVE),
    ("sim.kitti.*zero_share*", UNIT),
    ("sim.kitti.*_reflectivity", NONNEG),
    # ---- counts that may be 0
    ("execution.max_retries", COUNT0),
    ("*seed", COUNT0),
    ("*seeds", COUNT0),
    ("segmentation.num_threads", COUNT0),  # 0: torch's default
    ("odometry.workers", Range(-1.0, what="KD-tree query threads; -1: all cores")),
    ("segmentation.prefetch_frames", COUNT0),  # 0: no filter thread
    ("segmentation.int8_calibration_frames", COUNT),
    ("graph.isam2.extra_updates", COUNT0),
    ("odometry.redeskew.iterations", COUNT0),
    ("segmentation.fv_prune_iterations", COUNT0),  # 0: no third phase of the front view
    ("localization.reloc.lost_after", COUNT0),
    ("sim.world.outside_houses", COUNT0),
    ("features.ground.ground_rows", COUNT0),  # 0: no ground
    ("sim.days.occupancy", UNIT),
    ("sim.days.churn", UNIT),
    ("sim.days.foliage_scale", POSITIVE),
    ("sim.days.day", COUNT),
    ("sim.days.*", COUNT0),  # people, cars, bins ... per day
    # ---- ranges [min, max]
    ("sim.route.*_mps", POSITIVE.as_pair()),
    ("sim.route.stop_s", POSITIVE.as_pair()),
    ("sim.gps.outage_s", POSITIVE.as_pair()),
    ("sim.world.building_height_m", POSITIVE.as_pair()),
    ("sim.street.*_probability", UNIT),
    ("sim.street.people_factor", NONNEG),
    ("sim.street.*_deg", Range(0.0, 60.0, what="an angle from the vertical (deg)").as_pair()),
    ("sim.street.hedge_share", UNIT),
    ("sim.street.shrub_share", UNIT),
    ("sim.street.bench_share", UNIT),
    ("sim.street.stand_share", UNIT),
    ("sim.street.small_tree_share", UNIT),
    ("sim.street.gap_m", NONNEG.as_pair()),
    ("sim.street.*_m", POSITIVE.as_pair()),
    ("sim.street.objects_per_block", COUNT0.as_pair()),
    ("localization.placerec.correlative.min_score", UNIT),  # share of the scan's occupied cells
    ("localization.placerec.correlative.blur_cells", NONNEG),  # 0: no blur
    ("localization.placerec.correlative.band_m",
     Range(-5.0, 10.0, what="height over the ground (m)").as_pair()),
    # ---- by name
    ("*probability", UNIT),
    ("*dropout", UNIT),
    ("*_fraction", UNIT),
    ("*ratio", UNIT),
    ("*min_overlap", UNIT),
    ("*voxel_m", VOXEL),
    ("*noise*", NONNEG),  # simulated noise may be off
    ("sim.gps.reported_sigma*", SIGMA),  # the covariance the GPS fixes report
    ("sim.*sigma*", NONNEG),  # a perfect simulated sensor has sigma 0
    ("*sigma*", SIGMA),
    ("*_threshold", POSITIVE),
    ("*fitness_max", POSITIVE),
    ("*mahalanobis_gate", POSITIVE),
    ("*robust_k", POSITIVE),
    ("*class_weight*", POSITIVE),
    ("*learning_rate", POSITIVE),
    ("*covariance_scale", POSITIVE),
    ("*accel", POSITIVE),
    ("*decel", POSITIVE),
    # ---- by unit suffix: sizes, distances, angles, times, rates are positive
    ("*_m", POSITIVE),
    ("*_m2", POSITIVE),
    ("*_rad", POSITIVE),
    ("*_deg", POSITIVE),
    ("*_s", POSITIVE),
    ("*_hz", POSITIVE),
    ("*_mps", POSITIVE),
)

#: (section, smaller key, larger key): the first must not exceed the second.
ORDERED: tuple[tuple[str, str, str], ...] = (
    ("sensor", "min_range_m", "max_range_m"),
    ("sensor", "max_range_m", "max_point_range_m"),  # a point the sensor can measure is never dropped
    ("graph", "map_match.min_rot_sigma_rad", "map_match.max_rot_sigma_rad"),
    ("graph", "map_match.min_trans_sigma_m", "map_match.max_trans_sigma_m"),
)


def rule_for(key: str, value: Any) -> Range | None:
    """The range of the dotted ``key`` (list indices left out), or None for a float no rule names."""
    for pattern, rng in RULES:
        if fnmatchcase(key, pattern):
            return rng
    if isinstance(value, int):
        return COUNT
    return None


def leaves(data: Any, key: str = "", shown: str = "") -> Iterator[tuple[str, str, Any]]:
    """(pattern key, key as shown to the user, value) of every number or list of numbers in ``data``."""
    if isinstance(data, dict):
        for k, v in data.items():
            yield from leaves(v, f"{key}.{k}" if key else str(k), f"{shown}.{k}" if shown else str(k))
    elif isinstance(data, list | tuple) and data and all(isinstance(v, dict) for v in data):
        for i, v in enumerate(data):
            yield from leaves(v, key, f"{shown}[{i}]")
    elif isinstance(data, list | tuple):
        if all(_number(v) for v in data):
            yield key, shown, list(data)
    elif _number(data):
        yield key, shown, data


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _value_problem(rng: Range, value: Any) -> str | None:
    if isinstance(value, list):
        for i, v in enumerate(value):
            p = rng.problem(float(v))
            if p:
                return f"item {i} = {v!r} {p}"
        if rng.pair and len(value) == 2 and value[0] > value[1]:
            return f"= {value!r}: a [min, max] range whose min exceeds its max"
        return None
    p = rng.problem(float(value))
    return None if p is None else f"= {value!r} {p}"


def range_problems(section: str, data: dict[str, Any]) -> list[tuple[str, str]]:
    """(dotted key, what is wrong) for every value of ``section`` outside its range."""
    out = []
    for key, shown, value in leaves(data):
        rng = rule_for(f"{section}.{key}", value if not isinstance(value, list) else (value[0] if value
                                                                                      else 0.0))
        if rng is None:
            rng = SIGNED
        p = _value_problem(rng, value)
        if p:
            out.append((f"{section}.{shown}", p))
    for sec, small, large in ORDERED:
        if sec != section:
            continue
        a, b = _get(data, small), _get(data, large)
        if _number(a) and _number(b) and a > b:
            out.append((f"{section}.{small}", f"= {a!r} exceeds '{section}.{large}' = {b!r}"))
    return out


def _get(data: dict[str, Any], dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(data, dict) or part not in data:
            return None
        data = data[part]
    return data


def check_ranges(section: str, data: dict[str, Any], where: Callable[[str], Path]) -> None:
    """ConfigError naming the file (``where(dotted key)``) and the key of every value out of range."""
    problems = range_problems(section, data)
    if not problems:
        return
    larger = {f"{sec}.{small}": f"{sec}.{large}" for sec, small, large in ORDERED}
    by_file: dict[Path, list[str]] = {}
    for key, what in problems:
        other = larger.get(key)
        if other is not None and f"exceeds '{other}'" in what and where(other) != where(key):
            what += f" (set in {where(other)})"  # the pair comes from two files: name both
        by_file.setdefault(where(key), []).append(f"'{key}' {what}")
    raise ConfigError("; ".join(f"{path}: " + "; ".join(items) for path, items in by_file.items()))


def uncovered_keys(data: dict[str, dict[str, Any]]) -> list[str]:
    """Float keys of a full config (section -> data) that no rule names (the test keeps this empty)."""
    out = []
    for section, values in data.items():
        for key, shown, value in leaves(values):
            probe = value[0] if isinstance(value, list) and value else value
            if isinstance(value, list) and not value:
                continue
            if rule_for(f"{section}.{key}", probe) is None:
                out.append(f"{section}.{shown}")
    return out
