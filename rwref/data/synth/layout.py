"""The town: a square grid of city blocks separated by roads, and its scenery.

Geometry (all in the global frame, metres, ground at z = 0):
* road centre lines at x = k * pitch and y = k * pitch, k = 0 .. n_blocks;
  roads are ``road_width`` wide (2 driving lanes, 2 parking lanes);
* block (i, j) fills [i pitch + w/2, (i+1) pitch - w/2] in x (likewise y), w the
  road width; from its edge (the curb) inwards: a sidewalk, a grass strip with
  street trees, hedges and lamps, then the block's interior;
* block types: "built" (buildings of varied height on lots), "park" (grass,
  trees, hedges, paths), "parking" (an other-flat lot with bays) and
  "construction" (an other-flat site with a half-built structure).
Outside the outer ring road the ground is terrain.

The ground labels are rectangles (``PrimitiveBuilder.rect``): the whole town is
driveable surface, each block puts its sidewalk over it and its interior over
that. Annotated objects (parked cars, barriers, ...) are not made here but in
``agents.py``; this module tells it where the parking bays and sites are.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import pmath
from .primitives import PrimitiveBuilder, PrimitiveSet

__all__ = ["TownGeometry", "Town", "build_town", "BLOCK_TYPES", "route_blocks"]

BLOCK_TYPES = ("built", "park", "parking", "construction")

# lidarseg raw indices used by the scenery (rwref.data.classes.LIDARSEG_CATEGORIES)
RAW_ROAD, RAW_FLAT_OTHER, RAW_SIDEWALK, RAW_TERRAIN = 24, 25, 26, 27
RAW_MANMADE, RAW_VEGETATION = 28, 30

FACADES = [(0.78, 0.72, 0.60), (0.62, 0.34, 0.28), (0.60, 0.62, 0.66), (0.85, 0.83, 0.78),
           (0.45, 0.50, 0.58), (0.72, 0.60, 0.45)]


@dataclass(frozen=True)
class TownGeometry:
    n_blocks: int = 8
    block_size: float = 50.0        # curb to curb
    road_width: float = 12.0
    sidewalk_width: float = 4.0
    strip_width: float = 2.0        # grass strip inside the sidewalk
    drive_offset: float = 1.9       # lane centre, right of the road centre line
    bike_offset: float = 3.0
    curb_gap: float = 0.25          # parked vehicles keep this from the curb

    @property
    def pitch(self) -> float:
        return self.block_size + self.road_width

    @property
    def half_road(self) -> float:
        return 0.5 * self.road_width

    def node_xy(self, i, j) -> np.ndarray:
        return np.array([i * self.pitch, j * self.pitch], dtype=np.float64)

    def block_rect(self, i, j, inset: float = 0.0) -> tuple:
        x0 = i * self.pitch + self.half_road + inset
        y0 = j * self.pitch + self.half_road + inset
        x1 = (i + 1) * self.pitch - self.half_road - inset
        y1 = (j + 1) * self.pitch - self.half_road - inset
        return (x0, y0, x1, y1)

    def park_offset(self, width: float) -> float:
        """Lateral offset of a parked vehicle of this width (right of the centre line)."""
        return self.half_road - self.curb_gap - 0.5 * width

    def road_paint(self, x, y) -> np.ndarray:
        """Painted road markings at ground points (x, y): dashed centre lines,
        parking-lane edge lines and zebra crossings before each intersection."""
        x, y = np.asarray(x), np.asarray(y)
        p, h = self.pitch, self.half_road
        du = x - np.round(x / p) * p          # offset from the nearest x = k p line
        dv = y - np.round(y / p) * p
        in_x_road = np.abs(dv) <= h           # on a road running along x
        in_y_road = np.abs(du) <= h
        crossing = in_x_road & in_y_road
        paint = np.zeros(np.broadcast(x, y).shape, dtype=bool)
        for along, across, on_road in ((du, dv, in_x_road), (dv, du, in_y_road)):
            # `along` is measured from the nearest intersection centre along the road.
            straight = on_road & ~crossing
            centre = straight & (np.abs(across) < 0.09) & (np.mod(along, 6.0) < 3.0) \
                & (np.abs(along) > h + 4.0)
            edge = straight & (np.abs(np.abs(across) - (h - 2.2)) < 0.07) & (np.abs(along) > h + 4.0)
            zebra = straight & (np.abs(along) > h + 0.8) & (np.abs(along) < h + 3.6) \
                & (np.mod(across, 1.0) < 0.5) & (np.abs(across) < h - 0.3)
            paint |= centre | edge | zebra
        return paint


@dataclass
class Town:
    geometry: TownGeometry
    block_types: np.ndarray                       # (n, n) indices into BLOCK_TYPES
    scenery: PrimitiveSet                         # static, not annotated
    parking_bays: list = field(default_factory=list)        # [(x, y, yaw)]
    construction_sites: list = field(default_factory=list)  # [(xmin, ymin, xmax, ymax, cx, cy)]
    # (cx, cy): centre of the half-built structure; its crane stands at (cx - 10, cy + 10)


def route_blocks(geometry: TownGeometry, route_nodes, start_node, start_dir) -> set:
    """Blocks bordering the road segments of a route (``path.grid_route`` output)."""
    blocks = set()
    segments = [(tuple(start_node), start_dir)] + [(rn.node, rn.dir_out) for rn in route_nodes]
    for (i, j), d in segments:
        if d in (0, 2):            # a segment along x leaving node (i, j)
            i0 = i if d == 0 else i - 1
            candidates = [(i0, j - 1), (i0, j)]
        else:                      # a segment along y
            j0 = j if d == 1 else j - 1
            candidates = [(i - 1, j0), (i, j0)]
        blocks.update(c for c in candidates
                      if 0 <= c[0] < geometry.n_blocks and 0 <= c[1] < geometry.n_blocks)
    return blocks


def build_town(geometry: TownGeometry, rng: np.random.Generator, near_blocks=()) -> Town:
    """Draw block types and scenery. ``near_blocks``: blocks beside the ego route;
    among them at least one parking lot and one construction site are forced."""
    n = geometry.n_blocks
    types = rng.choice(len(BLOCK_TYPES), size=(n, n), p=[0.6, 0.2, 0.12, 0.08])
    near = sorted(near_blocks)
    if len(near) >= 2:
        pick = rng.choice(len(near), size=2, replace=False)
        types[near[pick[0]]] = BLOCK_TYPES.index("parking")
        types[near[pick[1]]] = BLOCK_TYPES.index("construction")
    b = PrimitiveBuilder()
    b.default_ground(RAW_TERRAIN, (0.36, 0.45, 0.24), "grass")
    p, h = geometry.pitch, geometry.half_road
    b.rect(-h, -h, n * p + h, n * p + h, RAW_ROAD, (0.27, 0.27, 0.29), "asphalt")
    town = Town(geometry, types, None)
    for i in range(n):
        for j in range(n):
            b.rect(*geometry.block_rect(i, j), RAW_SIDEWALK, (0.62, 0.62, 0.60), "paving")
            kind = BLOCK_TYPES[types[i, j]]
            _street_furniture(b, geometry, rng, i, j, with_strip=kind in ("built", "park"))
            {"built": _built_block, "park": _park_block, "parking": _parking_block,
             "construction": _construction_block}[kind](b, geometry, rng, i, j, town)
    _intersection_poles(b, geometry, rng)
    town.scenery = b.build()
    return town


# ----------------------------------------------------------------------------- scenery pieces

def _tree(b, rng, x, y, scale=1.0):
    trunk_h = rng.uniform(1.8, 3.2) * scale
    r_crown = rng.uniform(1.4, 2.4) * scale
    b.cylinder(x, y, 0.0, trunk_h + 0.5 * r_crown, rng.uniform(0.16, 0.3), RAW_VEGETATION,
               rgb=(0.36, 0.25, 0.16), pattern="plain")
    green = np.array([0.20, 0.42, 0.16]) * rng.uniform(0.8, 1.2)
    b.sphere((x, y, trunk_h + r_crown), r_crown, RAW_VEGETATION, rgb=tuple(green), pattern="leafy")


def _hedge(b, rng, x, y, length, yaw):
    b.box((x, y, 0.6), (0.5 * length, 0.45, 0.6 * rng.uniform(0.9, 1.4)), yaw, RAW_VEGETATION,
          rgb=(0.16, 0.34, 0.13), pattern="leafy")


def _lamp(b, x, y, toward):
    """A street lamp: a pole and a head that leans over the road (``toward`` unit 2D)."""
    b.cylinder(x, y, 0.0, 6.5, 0.15, RAW_MANMADE, rgb=(0.35, 0.36, 0.38), pattern="plain")
    hx, hy = x + 0.6 * toward[0], y + 0.6 * toward[1]
    b.box((hx, hy, 6.4), (0.7, 0.2, 0.12), pmath.arctan2(toward[1], toward[0]), RAW_MANMADE,
          rgb=(0.30, 0.30, 0.32), pattern="plain")


def _block_sides(geometry, i, j, inset):
    """For each side of block (i, j): (start xy, unit direction along, inward normal, length)."""
    x0, y0, x1, y1 = geometry.block_rect(i, j, inset)
    return [((x0, y0), (1.0, 0.0), (0.0, 1.0), x1 - x0), ((x1, y0), (0.0, 1.0), (-1.0, 0.0), y1 - y0),
            ((x1, y1), (-1.0, 0.0), (0.0, -1.0), x1 - x0), ((x0, y1), (0.0, -1.0), (1.0, 0.0), y1 - y0)]


def _street_furniture(b, geometry, rng, i, j, with_strip):
    """Lamps at the curb; a grass strip with street trees and hedges behind the sidewalk."""
    sw = geometry.sidewalk_width
    for start, along, inward, length in _block_sides(geometry, i, j, 0.5):
        for u in np.arange(rng.uniform(6, 14), length - 4, 24.0):
            x, y = start[0] + u * along[0], start[1] + u * along[1]
            _lamp(b, x, y, (-inward[0], -inward[1]))
    if not with_strip:
        return
    b.rect(*geometry.block_rect(i, j, sw), RAW_TERRAIN, (0.34, 0.46, 0.22), "grass")
    mid = sw + 0.5 * geometry.strip_width
    for start, along, inward, length in _block_sides(geometry, i, j, mid):
        u = rng.uniform(3, 8)
        while u < length - 3:
            x, y = start[0] + u * along[0], start[1] + u * along[1]
            if rng.random() < 0.7:
                _tree(b, rng, x, y)
                u += rng.uniform(8, 13)
            else:
                seg = rng.uniform(3, 6)
                _hedge(b, rng, x + 0.5 * seg * along[0], y + 0.5 * seg * along[1], seg,
                       pmath.arctan2(along[1], along[0]))
                u += seg + rng.uniform(3, 6)


def _building(b, rng, x0, y0, x1, y1):
    height = float(rng.choice([rng.uniform(5, 10), rng.uniform(10, 20), rng.uniform(20, 32)],
                              p=[0.4, 0.4, 0.2]))
    facade = FACADES[rng.integers(len(FACADES))]
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    hx, hy = 0.5 * (x1 - x0), 0.5 * (y1 - y0)
    b.box((cx, cy, 0.5 * height), (hx, hy, 0.5 * height), 0.0, RAW_MANMADE, rgb=facade,
          pattern="facade")
    if height > 12 and rng.random() < 0.5:      # a set-back top storey
        top = rng.uniform(3, 6)
        b.box((cx, cy, height + 0.5 * top), (0.6 * hx, 0.6 * hy, 0.5 * top), 0.0, RAW_MANMADE,
              rgb=facade, pattern="facade")


def _built_block(b, geometry, rng, i, j, town):
    x0, y0, x1, y1 = geometry.block_rect(i, j, geometry.sidewalk_width + geometry.strip_width + 1.0)
    nx, ny = rng.integers(2, 4), rng.integers(2, 4)
    gap = rng.uniform(2.0, 4.0)
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    for a in range(nx):
        for c in range(ny):
            lx0, lx1 = xs[a] + 0.5 * gap, xs[a + 1] - 0.5 * gap
            ly0, ly1 = ys[c] + 0.5 * gap, ys[c + 1] - 0.5 * gap
            roll = rng.random()
            if roll < 0.12:       # an open courtyard (other flat) instead of a building
                b.rect(lx0, ly0, lx1, ly1, RAW_FLAT_OTHER, (0.50, 0.47, 0.42), "parking")
            elif roll < 0.2:      # a small garden
                _tree(b, rng, 0.5 * (lx0 + lx1), 0.5 * (ly0 + ly1))
            else:
                shrink = rng.uniform(0.0, 0.2, size=4) * np.array([lx1 - lx0, ly1 - ly0] * 2) * 0.5
                _building(b, rng, lx0 + shrink[0], ly0 + shrink[1], lx1 - shrink[2], ly1 - shrink[3])


def _park_block(b, geometry, rng, i, j, town):
    x0, y0, x1, y1 = geometry.block_rect(i, j, geometry.sidewalk_width + geometry.strip_width)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    # Two crossing footpaths of other-flat ground.
    b.rect(cx - 1.5, y0, cx + 1.5, y1, RAW_FLAT_OTHER, (0.58, 0.52, 0.42), "plain")
    b.rect(x0, cy - 1.5, x1, cy + 1.5, RAW_FLAT_OTHER, (0.58, 0.52, 0.42), "plain")
    for _ in range(rng.integers(10, 20)):
        x, y = rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)
        if abs(x - cx) > 4 and abs(y - cy) > 4:
            _tree(b, rng, x, y, scale=rng.uniform(0.9, 1.5))
    for _ in range(rng.integers(2, 5)):
        x, y = rng.uniform(x0 + 4, x1 - 4), rng.uniform(y0 + 4, y1 - 4)
        if abs(x - cx) > 4 and abs(y - cy) > 4:
            _hedge(b, rng, x, y, rng.uniform(3, 8), rng.choice([0.0, np.pi / 2]))
    if rng.random() < 0.6:    # a pavilion
        b.box((cx + 8, cy + 8, 1.6), (2.5, 2.0, 1.6), 0.0, RAW_MANMADE, rgb=(0.70, 0.66, 0.58),
              pattern="plain")


def _parking_block(b, geometry, rng, i, j, town):
    x0, y0, x1, y1 = geometry.block_rect(i, j, geometry.sidewalk_width)
    b.rect(x0, y0, x1, y1, RAW_FLAT_OTHER, (0.40, 0.39, 0.38), "parking")
    # Rows of bays: cars stand perpendicular to the rows, facing +-y alternately.
    bay_w, bay_l = 2.6, 5.2
    for row, y_row in enumerate(np.arange(y0 + 4.0, y1 - 3.0, 2 * bay_l + 6.0)):
        for k, yy in enumerate((y_row + 0.5 * bay_l, y_row + 1.5 * bay_l)):
            if yy > y1 - 3.0:
                continue
            for x in np.arange(x0 + 3.0, x1 - 3.0, bay_w):
                town.parking_bays.append((x + 0.5 * bay_w, yy, np.pi / 2 if k == 0 else -np.pi / 2))
    b.box((x1 - 2.0, y1 - 2.0, 1.3), (1.2, 1.2, 1.3), 0.0, RAW_MANMADE, rgb=(0.75, 0.75, 0.70),
          pattern="plain")     # a pay booth


def _construction_block(b, geometry, rng, i, j, town):
    x0, y0, x1, y1 = geometry.block_rect(i, j, geometry.sidewalk_width)
    b.rect(x0, y0, x1, y1, RAW_FLAT_OTHER, (0.52, 0.45, 0.36), "plain")
    # A half-built structure: a slab on pillars, plus a tall crane mast.
    cx, cy = 0.5 * (x0 + x1) + rng.uniform(-5, 5), 0.5 * (y0 + y1) + rng.uniform(-5, 5)
    town.construction_sites.append((x0, y0, x1, y1, cx, cy))
    for sx in (-6, 0, 6):
        for sy in (-6, 0, 6):
            b.box((cx + sx, cy + sy, 2.0), (0.3, 0.3, 2.0), 0.0, RAW_MANMADE,
                  rgb=(0.66, 0.66, 0.64), pattern="plain")
    b.box((cx, cy, 4.2), (6.6, 6.6, 0.2), 0.0, RAW_MANMADE, rgb=(0.66, 0.66, 0.64), pattern="plain")
    b.box((cx - 10, cy + 10, 12.0), (0.8, 0.8, 12.0), 0.0, RAW_MANMADE, rgb=(0.85, 0.65, 0.15),
          pattern="plain")


def _intersection_poles(b, geometry, rng):
    """Traffic-light poles at two corners of every intersection."""
    h = geometry.half_road + 0.6
    for i in range(geometry.n_blocks + 1):
        for j in range(geometry.n_blocks + 1):
            cx, cy = geometry.node_xy(i, j)
            for sx, sy in ((1, 1), (-1, -1)):
                x, y = cx + sx * h, cy + sy * h
                b.cylinder(x, y, 0.0, 4.2, 0.15, RAW_MANMADE, rgb=(0.25, 0.25, 0.27), pattern="plain")
                b.box((x, y, 3.8), (0.2, 0.2, 0.5), 0.0, RAW_MANMADE, rgb=(0.12, 0.12, 0.12),
                      pattern="plain")
