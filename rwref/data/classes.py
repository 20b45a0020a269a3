"""Class tables: nuScenes lidarseg (32 raw classes) and Occ3D (18 classes).

Raw lidarseg indices are the ``index`` fields of nuScenes' ``category.json``
(0 = noise ... 29 = static.other, 30 = static.vegetation, 31 = vehicle.ego).
They are merged into the 16 lidarseg-challenge classes, which are Occ3D's
1..16; everything the challenge ignores goes to 0 ("others"), and 17 is free.
Readers build the merge from the names in ``category.json`` (see
``merge_lut_from_categories``), never from the indices alone.
"""

from __future__ import annotations

import numpy as np

__all__ = ["LIDARSEG_CATEGORIES", "OCC3D_CLASSES", "FREE", "NUM_OCC3D_CLASSES",
           "NON_AIR_CLASSES", "DYNAMIC_CLASSES", "RAW_TO_MERGED_NAME",
           "merge_lut_from_categories", "DEFAULT_MERGE_LUT", "OCC3D_PALETTE", "lidarseg_index"]

# (index, name) exactly as in nuScenes-lidarseg's category.json.
LIDARSEG_CATEGORIES = [
    (0, "noise"), (1, "animal"), (2, "human.pedestrian.adult"), (3, "human.pedestrian.child"),
    (4, "human.pedestrian.construction_worker"), (5, "human.pedestrian.personal_mobility"),
    (6, "human.pedestrian.police_officer"), (7, "human.pedestrian.stroller"),
    (8, "human.pedestrian.wheelchair"), (9, "movable_object.barrier"),
    (10, "movable_object.debris"), (11, "movable_object.pushable_pullable"),
    (12, "movable_object.trafficcone"), (13, "static_object.bicycle_rack"),
    (14, "vehicle.bicycle"), (15, "vehicle.bus.bendy"), (16, "vehicle.bus.rigid"),
    (17, "vehicle.car"), (18, "vehicle.construction"), (19, "vehicle.emergency.ambulance"),
    (20, "vehicle.emergency.police"), (21, "vehicle.motorcycle"), (22, "vehicle.trailer"),
    (23, "vehicle.truck"), (24, "flat.driveable_surface"), (25, "flat.other"),
    (26, "flat.sidewalk"), (27, "flat.terrain"), (28, "static.manmade"), (29, "static.other"),
    (30, "static.vegetation"), (31, "vehicle.ego"),
]

OCC3D_CLASSES = [
    "others", "barrier", "bicycle", "bus", "car", "construction_vehicle", "motorcycle",
    "pedestrian", "traffic_cone", "trailer", "truck", "driveable_surface", "other_flat",
    "sidewalk", "terrain", "manmade", "vegetation", "free",
]
FREE = 17
NUM_OCC3D_CLASSES = 18
NON_AIR_CLASSES = tuple(range(17))   # M in Eq. 11

# The classes whose objects can move between keyframes: vehicles, cyclists, people, and
# "others" (0), which holds animals, strollers, wheelchairs and personal mobility devices
# besides debris and pushables; the labels cannot tell these apart, nor parked from
# moving. The rest (barrier, traffic cone, the flat classes, manmade, vegetation) is the
# static background (img2occ/multiframe.py masks the neighbour frames' dynamic pixels).
DYNAMIC_CLASSES = tuple(OCC3D_CLASSES.index(n) for n in (
    "others", "bicycle", "bus", "car", "construction_vehicle", "motorcycle", "pedestrian",
    "trailer", "truck"))

# The lidarseg-challenge merge (raw name -> merged Occ3D name); unlisted -> "others".
RAW_TO_MERGED_NAME = {
    "movable_object.barrier": "barrier",
    "vehicle.bicycle": "bicycle",
    "vehicle.bus.bendy": "bus",
    "vehicle.bus.rigid": "bus",
    "vehicle.car": "car",
    "vehicle.construction": "construction_vehicle",
    "vehicle.motorcycle": "motorcycle",
    "human.pedestrian.adult": "pedestrian",
    "human.pedestrian.child": "pedestrian",
    "human.pedestrian.construction_worker": "pedestrian",
    "human.pedestrian.police_officer": "pedestrian",
    "movable_object.trafficcone": "traffic_cone",
    "vehicle.trailer": "trailer",
    "vehicle.truck": "truck",
    "flat.driveable_surface": "driveable_surface",
    "flat.other": "other_flat",
    "flat.sidewalk": "sidewalk",
    "flat.terrain": "terrain",
    "static.manmade": "manmade",
    "static.vegetation": "vegetation",
}


def merge_lut_from_categories(categories) -> np.ndarray:
    """A uint8 lookup table raw lidarseg index -> Occ3D class (0..16).

    ``categories``: iterable of (index, name) pairs, e.g. read from category.json.
    """
    categories = list(categories)
    size = max(i for i, _ in categories) + 1
    lut = np.zeros(size, dtype=np.uint8)
    for index, name in categories:
        merged = RAW_TO_MERGED_NAME.get(name, "others")
        lut[index] = OCC3D_CLASSES.index(merged)
    return lut


DEFAULT_MERGE_LUT = merge_lut_from_categories(LIDARSEG_CATEGORIES)


def lidarseg_index(name: str) -> int:
    for index, n in LIDARSEG_CATEGORIES:
        if n == name:
            return index
    raise KeyError(f"unknown lidarseg category {name!r}")


# Occ3D / OccWorld-style colours (RGB 0..255), one per Occ3D class; free is white.
OCC3D_PALETTE = np.array([
    [0, 0, 0],        # others
    [255, 120, 50],   # barrier
    [255, 192, 203],  # bicycle
    [255, 255, 0],    # bus
    [0, 150, 245],    # car
    [0, 255, 255],    # construction_vehicle
    [200, 180, 0],    # motorcycle
    [255, 0, 0],      # pedestrian
    [255, 240, 150],  # traffic_cone
    [135, 60, 0],     # trailer
    [160, 32, 240],   # truck
    [255, 0, 255],    # driveable_surface
    [139, 137, 137],  # other_flat
    [75, 0, 75],      # sidewalk
    [150, 240, 80],   # terrain
    [230, 230, 250],  # manmade
    [0, 175, 0],      # vegetation
    [255, 255, 255],  # free
], dtype=np.uint8)
