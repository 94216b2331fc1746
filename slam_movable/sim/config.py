"""``configs/sim.yaml``: every constant of the parking-lot simulator (the sensor's own constants live
in ``configs/sensor.yaml``). Lengths in metres, speeds in m/s, times in seconds, angles in degrees."""

from __future__ import annotations

from typing import Literal

from slam_movable.config import Strict


class OriginSim(Strict):
    """Geodetic origin of the ENU world frame (the lot's centre)."""

    lat0: float
    lon0: float
    alt0: float


class WorldSim(Strict):
    """Static layout; the seed jitters positions, counts and shapes inside these bounds."""

    size_m: tuple[float, float]  # parking area east-west x north-south
    ground_margin_m: float  # ground mesh extends this far beyond the parking area
    ground_cell_m: float  # ground mesh spacing
    label_cell_m: float  # raster for ground classes and paint
    roughness_m: float  # 1-sigma centimetre roughness of the asphalt (per ground vertex)
    relief_m: float  # amplitude of metre-scale undulations
    slope_max: float  # largest gentle overall slope (rise over run)
    drain_depth_m: float  # depth of the drain gutters along the aisles
    slot_m: tuple[float, float]  # parking slot width x depth
    aisle_m: float  # aisle width between two slot rows
    lane_m: float  # width of the front road, the perimeter road and the cross aisles
    island_m: float  # kerbed island between back-to-back slot rows
    sidewalk_m: float  # raised sidewalk in front of the supermarket
    kerb_m: float  # kerb height
    modules: tuple[int, int]  # min/max number of double slot rows (aisle with slots on both sides)
    middle_aisle_m: float  # the middle north-south cross aisle lies within +- this of the lot's centre
    building_height_m: tuple[float, float]
    pole_spacing_m: float  # light poles along the islands
    tree_spacing_m: float  # trees along islands and borders
    fence_post_m: float  # fence post spacing
    outside_houses: int  # buildings along the street south of the lot (structure for outside starts)


class StreetSim(Strict):
    """What a real street shows and the parking lot rarely does, for training worlds (docs/simulator.md,
    "Street realism"): clutter right behind and between parked cars, people who walk with a stride and
    swing their arms, more of them, walking along the slot rows too. Off in the benchmark world;
    ``tools/train_robust.py --street`` turns it on for the training worlds. With it off nothing draws
    from its random streams, so the simulator is bit-identical to the one before it existed."""

    enabled: bool  # False: the benchmark world (the documented figures)
    barrier_probability: float  # per island block and kerb strip: a hedge, wall or fence along it
    hedge_share: float  # of the barriers: trimmed hedges; the rest walls (60 %) and fences
    barrier_height_m: tuple[float, float]
    hedge_thickness_m: tuple[float, float]
    segment_m: tuple[float, float]  # barriers come in segments of this length ...
    gap_m: tuple[float, float]  # ... with gaps of this width between them
    objects_per_block: tuple[int, int]  # small static objects per island block: cabinets, posts, planters
    cabinet_width_m: tuple[float, float]  # utility cabinets: width (their depth is 0.3-0.7 m) ...
    cabinet_height_m: tuple[float, float]  # ... and height
    post_height_m: tuple[float, float]
    people_factor: float  # pedestrians and standing people per sequence: the day's counts times this
    stride_deg: tuple[float, float]  # walkers' legs swing this far from the vertical (each way) ...
    standing_stride_deg: tuple[float, float]  # ... standing people's stance
    arm_swing_deg: tuple[float, float]
    bag_probability: float  # a person carries a bag or a backpack
    shrub_share: float  # of the small static objects: loose shrubs (clumps of leaf blobs with gaps)
    bench_share: float  # of the other small static objects: benches (seat, legs, often a backrest) ...
    stand_share: float  # ... rows of empty bicycle stands (thin upright hoops) ...
    small_tree_share: float  # ... and small trees with a low sparse crown
    shrub_size_m: tuple[float, float]  # a shrub's width (its height is 0.6-1.2 times that)
    foliage_depth_m: float  # mean extra range of a return from vegetation: beams enter the foliage


class DaySim(Strict):
    """One recording day: occupancy of the slots and how the constellation changes between sequences."""

    day: int
    date: str
    occupancy: float  # fraction of slots with a parked vehicle
    churn: float  # fraction of parked vehicles replaced between two sequences of the day
    moving_cars: int  # vehicles driving the aisles during each sequence
    pedestrians: int  # people walking during each sequence
    standing_people: int  # people standing still (static movable objects)
    cyclists: int
    bicycles: int  # parked at the rack by the shop (static movable objects)
    bins: int  # changeable static things (differ by day)
    trolleys: int
    signs: int
    foliage_scale: float  # crown size of every tree and bush on this day


class SequenceSim(Strict):
    """One sequence as in the paper: recorded on ``day``; 01 and 03 cover the west part only, 05 and 06
    start outside what 01 and 03 cover."""

    name: str
    day: int
    frames: int
    hour: float  # local time of the first frame (manifest only)
    region: Literal["west", "all"]
    start: Literal["inside", "outside"]


class RouteSim(Strict):
    """Ego routes along the aisles: speeds 2-7 m/s, turns, stops."""

    speed_mps: tuple[float, float]
    turn_radius_m: float
    lateral_accel: float  # limits the speed in turns
    accel: float
    decel: float
    stop_probability: float  # chance to stop at an intersection
    stop_s: tuple[float, float]
    keep_right_m: float  # drive this far right of the lane centre
    outside_margin_m: float  # an "outside" start lies farther than this from every pose of 01 and 03
    mover_speed_mps: tuple[float, float]
    walk_speed_mps: tuple[float, float]
    cycle_speed_mps: tuple[float, float]
    mover_clearance_m: float  # movers keep at least this distance from the ego at all times


class LidarSim(Strict):
    """Simulator-side sensor effects (the laser table and range limits are in sensor.yaml)."""

    dropout: float  # random missing returns
    far_dropout: float  # extra dropout of dark targets at max range (scales with (r/max)^2 (1-refl))
    reflectivity_noise: float
    incidence_floor: float  # reflectivity factor at grazing incidence (1 at normal incidence)
    box_margin_m: float  # boxes are the objects' mesh bounds grown by this


class KittiProfileSim(Strict):
    """Profile "kitti" only (``SimConfig.profile``): returns calibrated against the real KITTI HDL-64E
    frames (docs/simulator.md, "Profile kitti"). Reflectivity r (after material x incidence + noise) of
    each group becomes ``clip(scale * r + offset)``; then a share of returns is set to 0:
    ``zero_share_near + (range / zero_share_range_m) ** zero_share_exponent`` (at most
    ``zero_share_max``) for every point, and per movable object a share drawn once per object from
    ``movable_zero_share`` (dark paint and glass), for people and cyclists from
    ``person_zero_share`` (cloth returns nearly every beam)."""

    ground_reflectivity: tuple[float, float]  # scale, offset: road, parking, markings, sidewalk, terrain
    static_reflectivity: tuple[float, float]  # the rest of the static world
    movable_reflectivity: tuple[float, float]  # vehicles, people, cyclists
    zero_share_near: float
    zero_share_range_m: float
    zero_share_exponent: float
    zero_share_max: float
    movable_zero_share: tuple[float, float]
    person_zero_share: tuple[float, float]


class GpsSim(Strict):
    """Consumer GPS: white noise plus a slowly drifting bias (Gauss-Markov random walk), dropouts."""

    rate_hz: float
    offset_s: float  # fix stamp after the frame stamp (inside the frame's period)
    sigma_m: float  # white horizontal noise, per axis
    sigma_up_m: float
    bias_sigma_m: float  # stationary std of the drifting bias, per horizontal axis
    bias_tau_s: float  # correlation time of the bias
    dropout: float  # probability of a missing fix
    outage_probability: float  # per fix, probability that an outage starts
    outage_s: tuple[float, float]
    reported_sigma_m: float  # horizontal 1-sigma written into the covariance
    reported_sigma_up_m: float


class DgpsSim(Strict):
    """DGPS ground truth: noise on the written poses."""

    position_sigma_m: float
    rotation_sigma_deg: float


class BenchSim(Strict):
    frames: int  # frames the benchmark times


class SimConfig(Strict):
    """The simulator's section, ``cfg.sim``."""

    seed: int  # the benchmark seed: the benchmark world and its 7 sequences (never used for training)
    # "default": the simulator the benchmark world and the documented figures were made with;
    # "kitti": calibrated against real KITTI HDL-64E statistics (docs/simulator.md), opt-in.
    profile: Literal["default", "kitti"] = "default"
    frames: int | None = None  # cap on frames per sequence (None: each sequence's own count)
    origin: OriginSim
    world: WorldSim
    days: list[DaySim]
    sequences: list[SequenceSim]
    route: RouteSim
    lidar: LidarSim
    kitti: KittiProfileSim
    street: StreetSim
    gps: GpsSim
    dgps: DgpsSim
    bench: BenchSim
