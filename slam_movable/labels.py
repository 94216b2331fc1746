"""SemanticKITTI class ids and which of them are *movable*.

The label of a point is a uint32: the low 16 bits are the semantic class, the high 16 bits the
instance id (SemanticKITTI's convention). *Movable* follows the paper (Sec. III-A: every KITTI class
that can move, i.e. vehicles, vans, trucks, cyclists, pedestrians, trams and misc) mapped onto the
SemanticKITTI taxonomy: car, bicycle, motorcycle, truck, other-vehicle, person, bicyclist,
motorcyclist, and all of their ``moving-*`` variants.
"""

from __future__ import annotations

import numpy as np

UNLABELED = 0
OUTLIER = 1
CAR = 10
BICYCLE = 11
BUS = 13
MOTORCYCLE = 15
ON_RAILS = 16
TRUCK = 18
OTHER_VEHICLE = 20
PERSON = 30
BICYCLIST = 31
MOTORCYCLIST = 32
ROAD = 40
PARKING = 44
SIDEWALK = 48
OTHER_GROUND = 49
BUILDING = 50
FENCE = 51
OTHER_STRUCTURE = 52
LANE_MARKING = 60
VEGETATION = 70
TRUNK = 71
TERRAIN = 72
POLE = 80
TRAFFIC_SIGN = 81
OTHER_OBJECT = 99
MOVING_CAR = 252
MOVING_BICYCLIST = 253
MOVING_PERSON = 254
MOVING_MOTORCYCLIST = 255
MOVING_ON_RAILS = 256
MOVING_BUS = 257
MOVING_TRUCK = 258
MOVING_OTHER_VEHICLE = 259

NAMES: dict[int, str] = {
    UNLABELED: "unlabeled", OUTLIER: "outlier", CAR: "car", BICYCLE: "bicycle", BUS: "bus",
    MOTORCYCLE: "motorcycle", ON_RAILS: "on-rails", TRUCK: "truck", OTHER_VEHICLE: "other-vehicle",
    PERSON: "person", BICYCLIST: "bicyclist", MOTORCYCLIST: "motorcyclist", ROAD: "road",
    PARKING: "parking", SIDEWALK: "sidewalk", OTHER_GROUND: "other-ground", BUILDING: "building",
    FENCE: "fence", OTHER_STRUCTURE: "other-structure", LANE_MARKING: "lane-marking",
    VEGETATION: "vegetation", TRUNK: "trunk", TERRAIN: "terrain", POLE: "pole",
    TRAFFIC_SIGN: "traffic-sign", OTHER_OBJECT: "other-object", MOVING_CAR: "moving-car",
    MOVING_BICYCLIST: "moving-bicyclist", MOVING_PERSON: "moving-person",
    MOVING_MOTORCYCLIST: "moving-motorcyclist", MOVING_ON_RAILS: "moving-on-rails",
    MOVING_BUS: "moving-bus", MOVING_TRUCK: "moving-truck", MOVING_OTHER_VEHICLE: "moving-other-vehicle",
}

#: Classes the movable filter removes (static and moving variants).
MOVABLE_CLASSES: frozenset[int] = frozenset({
    CAR, BICYCLE, BUS, MOTORCYCLE, ON_RAILS, TRUCK, OTHER_VEHICLE, PERSON, BICYCLIST, MOTORCYCLIST,
    MOVING_CAR, MOVING_BICYCLIST, MOVING_PERSON, MOVING_MOTORCYCLIST, MOVING_ON_RAILS, MOVING_BUS,
    MOVING_TRUCK, MOVING_OTHER_VEHICLE,
})

#: The moving-* code of each movable class (SemanticKITTI), used for objects in motion.
MOVING_OF: dict[int, int] = {
    CAR: MOVING_CAR, BICYCLIST: MOVING_BICYCLIST, PERSON: MOVING_PERSON, MOTORCYCLIST: MOVING_MOTORCYCLIST,
    ON_RAILS: MOVING_ON_RAILS, BUS: MOVING_BUS, TRUCK: MOVING_TRUCK, OTHER_VEHICLE: MOVING_OTHER_VEHICLE,
}

_MOVABLE_LUT = np.zeros(1 << 16, dtype=bool)
_MOVABLE_LUT[list(MOVABLE_CLASSES)] = True


def semantic(labels: np.ndarray) -> np.ndarray:
    """Semantic class (low 16 bits) of SemanticKITTI uint32 labels."""
    return (np.asarray(labels, dtype=np.uint32) & 0xFFFF).astype(np.uint16)


def instance(labels: np.ndarray) -> np.ndarray:
    """Instance id (high 16 bits) of SemanticKITTI uint32 labels."""
    return (np.asarray(labels, dtype=np.uint32) >> 16).astype(np.uint16)


def compose(semantic_ids: np.ndarray, instance_ids: np.ndarray | int = 0) -> np.ndarray:
    """uint32 SemanticKITTI label from semantic class and instance id."""
    inst = np.asarray(instance_ids, dtype=np.uint32)
    return (inst << 16) | (np.asarray(semantic_ids, dtype=np.uint32) & 0xFFFF)


def is_movable(labels: np.ndarray) -> np.ndarray:
    """Boolean mask: which points carry a movable class."""
    return _MOVABLE_LUT[semantic(labels)]
