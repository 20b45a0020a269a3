"""Agent categories: nuScenes names, box sizes and the primitives that draw them.

Sizes are nuScenes (width, length, height) in metres; the means are close to
the nuScenes training-set means per category. Every shape is built from boxes,
vertical cylinders and spheres that lie inside the annotated box (length along
the heading), so lidar hits on an agent are inside its annotation, as in
nuScenes. All parts carry the agent's instance id and its raw lidarseg class.
"""

from __future__ import annotations

import numpy as np

from .. import pmath
from ..classes import lidarseg_index
from .primitives import PrimitiveBuilder

__all__ = ["CATEGORY_SIZES", "draw_size", "Appearance", "draw_appearance", "add_agent_shape"]

# category: (mean wlh, std wlh)
CATEGORY_SIZES = {
    "vehicle.car": ((1.95, 4.62, 1.73), (0.10, 0.30, 0.12)),
    "vehicle.truck": ((2.50, 6.90, 2.85), (0.12, 0.80, 0.25)),
    "vehicle.bus.rigid": ((2.94, 11.2, 3.47), (0.05, 0.50, 0.12)),
    "vehicle.bicycle": ((0.60, 1.70, 1.28), (0.03, 0.08, 0.05)),
    "vehicle.motorcycle": ((0.77, 2.11, 1.47), (0.05, 0.12, 0.08)),
    "human.pedestrian.adult": ((0.67, 0.73, 1.77), (0.05, 0.08, 0.08)),
    "movable_object.barrier": ((2.53, 0.50, 0.98), (0.15, 0.04, 0.05)),
    "movable_object.trafficcone": ((0.41, 0.41, 1.07), (0.03, 0.03, 0.08)),
    "movable_object.pushable_pullable": ((0.62, 0.70, 1.10), (0.05, 0.05, 0.08)),
    "static_object.bicycle_rack": ((0.50, 3.00, 0.90), (0.03, 0.30, 0.05)),
    "vehicle.construction": ((2.85, 6.40, 3.20), (0.15, 0.50, 0.20)),
    "vehicle.trailer": ((2.50, 9.00, 3.50), (0.10, 1.00, 0.20)),
}

CAR_COLOURS = [(0.75, 0.08, 0.08), (0.08, 0.20, 0.60), (0.85, 0.85, 0.85), (0.10, 0.10, 0.10),
               (0.55, 0.57, 0.60), (0.10, 0.45, 0.20), (0.85, 0.65, 0.10), (0.30, 0.55, 0.80)]
CLOTHES = [(0.15, 0.15, 0.45), (0.55, 0.10, 0.10), (0.10, 0.40, 0.20), (0.80, 0.75, 0.20),
           (0.20, 0.20, 0.20), (0.70, 0.40, 0.60), (0.90, 0.90, 0.88)]
SKIN = [(0.85, 0.68, 0.55), (0.60, 0.42, 0.30), (0.40, 0.27, 0.18)]
DARK = (0.08, 0.08, 0.09)
GLASS = (0.12, 0.16, 0.22)


def draw_size(category: str, rng: np.random.Generator) -> np.ndarray:
    """A (w, l, h) size around the category mean (clipped to +-2 std)."""
    mean, std = (np.array(v) for v in CATEGORY_SIZES[category])
    return mean + np.clip(rng.normal(size=3), -2, 2) * std


class Appearance(dict):
    """Colours of an agent's parts, e.g. {"body": rgb, "rider": rgb, "skin": rgb}."""


def draw_appearance(category: str, rng: np.random.Generator) -> Appearance:
    pick = lambda table: tuple(float(v) for v in table[rng.integers(len(table))])   # noqa: E731
    a = Appearance(body=pick(CAR_COLOURS), rider=pick(CLOTHES), skin=pick(SKIN))
    if category == "vehicle.bus.rigid":
        a["body"] = pick([(0.85, 0.15, 0.10), (0.95, 0.75, 0.10), (0.15, 0.35, 0.75)])
    elif category == "vehicle.truck":
        a["cargo"] = pick([(0.90, 0.90, 0.88), (0.60, 0.62, 0.64), (0.20, 0.30, 0.55)])
    elif category == "vehicle.construction":
        a["body"] = (0.92, 0.70, 0.08)
    elif category == "vehicle.trailer":
        a["body"] = pick([(0.88, 0.88, 0.86), (0.55, 0.57, 0.60), (0.70, 0.20, 0.15)])
    elif category == "movable_object.pushable_pullable":
        a["body"] = pick([(0.10, 0.35, 0.15), (0.15, 0.20, 0.45), (0.35, 0.35, 0.35)])
    return a


def add_agent_shape(b: PrimitiveBuilder, category: str, size, center_xy, yaw: float, inst: int,
                    look: Appearance, ridden: bool = True) -> None:
    """Add the primitives of one agent with box centre (x, y, h/2), size (w, l, h) and yaw."""
    w, l, h = (float(v) for v in size)
    raw = lidarseg_index(category)
    c, s = pmath.cos(yaw), pmath.sin(yaw)

    def part(forward, z0, z1, length, width, rgb, pattern="plain"):
        """A box part: centre ``forward`` metres ahead of the agent centre, z in [z0, z1]."""
        x, y = center_xy[0] + forward * c, center_xy[1] + forward * s
        b.box((x, y, 0.5 * (z0 + z1)), (0.5 * length, 0.5 * width, 0.5 * (z1 - z0)), yaw, raw, inst,
              rgb, pattern)

    body = look["body"]
    if category == "vehicle.car":
        part(0.0, 0.0, 0.25, l - 0.6, w - 0.1, DARK)                        # tyres / chassis
        part(0.0, 0.25, 0.6 * h, l, w, body)
        part(-0.05 * l, 0.6 * h, h, 0.55 * l, w - 0.2, GLASS, "glass")
    elif category == "vehicle.truck":
        part(0.0, 0.0, 0.45, l - 0.8, w - 0.1, DARK)
        part(0.5 * l - 1.1, 0.45, 0.85 * h, 2.1, w, body)                   # cab at the front
        part(0.5 * l - 1.1, 0.6 * h, 0.82 * h, 2.2, w - 0.2, GLASS, "glass")   # 5 cm proud
        part(-1.2, 0.45, h, l - 2.4, w, look["cargo"])
    elif category == "vehicle.bus.rigid":
        part(0.0, 0.0, 0.35, l - 1.5, w - 0.1, DARK)
        part(0.0, 0.35, h, l, w, body, "bus")
    elif category == "vehicle.construction":
        part(0.0, 0.0, 0.9, l, w, DARK)                                      # tracks
        part(-0.15 * l, 0.9, 0.62 * h, 0.7 * l, w - 0.2, body)
        part(-0.15 * l, 0.62 * h, h, 0.3 * l, 0.45 * w, GLASS, "glass")      # cabin
        part(0.35 * l, 0.9, 0.5 * h, 0.3 * l, 0.3 * w, body)                 # boom stub
    elif category == "vehicle.trailer":
        part(0.0, 0.0, 1.0, l - 1.0, w - 0.3, DARK)
        part(0.0, 1.0, h, l, w, body)
    elif category in ("vehicle.bicycle", "vehicle.motorcycle"):
        frame_h = 1.0 if category == "vehicle.bicycle" else 1.1
        frame_w = 0.3 if category == "vehicle.bicycle" else 0.5
        part(0.0, 0.0, min(frame_h, h), l, frame_w, DARK if category == "vehicle.bicycle" else body)
        if ridden and h > frame_h + 0.2:
            part(-0.1 * l, frame_h - 0.1, h - 0.25, 0.35 * l, min(0.45, w), look["rider"])
            b.sphere((center_xy[0] - 0.1 * l * c, center_xy[1] - 0.1 * l * s, h - 0.13), 0.12,
                     raw, inst, look["skin"], "plain")
    elif category == "human.pedestrian.adult":
        r = 0.5 * min(w, l) * 0.75
        b.cylinder(center_xy[0], center_xy[1], 0.0, h - 0.26, r, raw, inst, look["rider"], "plain")
        b.sphere((center_xy[0], center_xy[1], h - 0.13), 0.13, raw, inst, look["skin"], "plain")
    elif category == "movable_object.barrier":
        part(0.0, 0.0, h, l, w, (0.85, 0.15, 0.10), "striped")
    elif category == "movable_object.trafficcone":
        b.cylinder(center_xy[0], center_xy[1], 0.0, h, 0.45 * min(w, l), raw, inst,
                   (0.95, 0.45, 0.05), "banded")
    elif category == "movable_object.pushable_pullable":
        part(0.0, 0.0, h, l, w, body)
    elif category == "static_object.bicycle_rack":
        part(0.0, 0.0, h, l, w, (0.55, 0.56, 0.58))
    else:
        raise ValueError(f"add_agent_shape: no shape for category {category!r}")
