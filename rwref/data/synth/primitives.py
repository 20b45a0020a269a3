"""The primitive table: the analytic geometry the ray caster and the voxeliser read.

The world is made of four kinds of primitive, all in one frame (global, or the
ego frame after ``objects_in_frame``):

* ground rectangles, axis-aligned on the plane z = 0, ``rects`` (Ng, 4) =
  [xmin, ymin, xmax, ymax]. They only *label* the ground: the plane itself is
  infinite. Where rectangles overlap the LAST one wins; where none covers a
  point the "default ground" label applies.
* boxes yawed about z, ``boxes`` (Nb, 8) = [cx, cy, cz, hx, hy, hz, cos, sin]:
  centre, half sizes along the box's own x (its heading, the "length"), y (the
  "width") and z, and the cosine/sine of the yaw.
* vertical capped cylinders, ``cylinders`` (Nc, 5) = [cx, cy, z0, z1, r].
* spheres, ``spheres`` (Ns, 4) = [cx, cy, cz, r].

Every primitive has a global index p in the order
    boxes [0, Nb) | cylinders [Nb, Nb+Nc) | spheres [.., +Ns) | rects [.., +Ng) | default ground
so P = Nb + Nc + Ns + Ng + 1, and four attribute arrays of length P:
``raw`` (uint8 lidarseg index, ``rwref.data.classes``), ``inst`` (int64 annotated
instance id, -1 for scenery), ``rgb`` (float32 albedo 0..1) and ``pattern``
(int16 procedural texture id, see ``rwref.data.synth.camera_render``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import pmath

__all__ = ["PrimitiveSet", "PrimitiveBuilder", "PATTERNS"]

# Procedural texture ids (the look is defined in camera_render.py).
PATTERNS = {
    "plain": 0,      # albedo with a little value noise
    "facade": 1,     # building: window grid on walls, darker roof
    "paving": 2,     # sidewalk: square tiles
    "parking": 3,    # other_flat: parking-bay lines
    "leafy": 4,      # vegetation: strong blotchy noise
    "asphalt": 5,    # road: fine noise plus painted markings
    "striped": 6,    # barrier: red/white diagonal stripes
    "banded": 7,     # traffic cone: white band
    "glass": 8,      # vehicle cabins / windows: dark and slightly blue
    "bus": 9,        # bus body: window band
    "grass": 10,     # terrain: mottled green/brown
}


@dataclass
class PrimitiveSet:
    boxes: np.ndarray       # (Nb, 8) float64
    cylinders: np.ndarray   # (Nc, 5) float64
    spheres: np.ndarray     # (Ns, 4) float64
    rects: np.ndarray       # (Ng, 4) float64
    raw: np.ndarray         # (P,) uint8
    inst: np.ndarray        # (P,) int64
    rgb: np.ndarray         # (P, 3) float32
    pattern: np.ndarray     # (P,) int16

    def __post_init__(self):
        for name, arr, cols in (("boxes", self.boxes, 8), ("cylinders", self.cylinders, 5),
                                ("spheres", self.spheres, 4), ("rects", self.rects, 4)):
            if arr.ndim != 2 or arr.shape[1] != cols:
                raise ValueError(f"PrimitiveSet.{name}: expected shape (N, {cols}), got {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"PrimitiveSet.{name}: non-finite geometry")
        p = self.num_primitives
        for name in ("raw", "inst", "pattern"):
            if getattr(self, name).shape != (p,):
                raise ValueError(f"PrimitiveSet.{name}: expected shape ({p},), got "
                                 f"{getattr(self, name).shape}")
        if self.rgb.shape != (p, 3):
            raise ValueError(f"PrimitiveSet.rgb: expected shape ({p}, 3), got {self.rgb.shape}")

    # ------------------------------------------------------------------ sizes
    @property
    def counts(self) -> tuple:
        return (len(self.boxes), len(self.cylinders), len(self.spheres), len(self.rects))

    @property
    def num_objects(self) -> int:
        """Boxes + cylinders + spheres (the primitives that have a volume)."""
        nb, nc, ns, _ = self.counts
        return nb + nc + ns

    @property
    def num_primitives(self) -> int:
        return sum(self.counts) + 1

    @property
    def default_ground_index(self) -> int:
        return self.num_primitives - 1

    # ------------------------------------------------------------- geometry
    def object_bounds(self):
        """Bird's-eye bounding circles and height ranges of the volume primitives.

        Returns centres (No, 2), radii (No,), z_low (No,), z_high (No,) in the
        global index order boxes | cylinders | spheres.
        """
        b, c, s = self.boxes, self.cylinders, self.spheres
        centres = np.concatenate([b[:, :2], c[:, :2], s[:, :2]]).reshape(-1, 2)
        radii = np.concatenate([pmath.hypot(b[:, 3], b[:, 4]), c[:, 4], s[:, 3]])
        z_low = np.concatenate([b[:, 2] - b[:, 5], c[:, 2], s[:, 2] - s[:, 3]])
        z_high = np.concatenate([b[:, 2] + b[:, 5], c[:, 3], s[:, 2] + s[:, 3]])
        return centres, radii, z_low, z_high

    def rect_bounds(self):
        """Bounding circles of the ground rectangles: centres (Ng, 2), radii (Ng,)."""
        r = self.rects
        centres = 0.5 * (r[:, :2] + r[:, 2:])
        radii = 0.5 * pmath.hypot(r[:, 2] - r[:, 0], r[:, 3] - r[:, 1])
        return centres.reshape(-1, 2), radii

    # ------------------------------------------------------------ selection
    def select(self, keep_objects: np.ndarray, keep_rects: np.ndarray) -> "PrimitiveSet":
        """The subset with the given volume primitives (No,) and rectangles (Ng,) kept.

        Order is preserved, so "the last rectangle wins" still holds.
        """
        nb, nc, ns, ng = self.counts
        keep_objects = np.asarray(keep_objects, dtype=bool)
        keep_rects = np.asarray(keep_rects, dtype=bool)
        if keep_objects.shape != (nb + nc + ns,) or keep_rects.shape != (ng,):
            raise ValueError("PrimitiveSet.select: keep masks do not match the set's counts")
        kb, kc, ks = keep_objects[:nb], keep_objects[nb:nb + nc], keep_objects[nb + nc:]
        keep_all = np.concatenate([keep_objects, keep_rects, [True]])
        return PrimitiveSet(self.boxes[kb], self.cylinders[kc], self.spheres[ks],
                            self.rects[keep_rects], self.raw[keep_all], self.inst[keep_all],
                            self.rgb[keep_all], self.pattern[keep_all])

    def cull_disc(self, centre_xy, radius: float) -> "PrimitiveSet":
        """Keep what may reach into the disc of ``radius`` around ``centre_xy`` (bird's eye).

        Exact for rays that start inside the disc and stop within it: anything
        outside cannot be hit by them.
        """
        centre_xy = np.asarray(centre_xy, dtype=np.float64)
        oc, orad, _, _ = self.object_bounds()
        rc, rrad = self.rect_bounds()
        keep_o = pmath.hypot(*(oc - centre_xy).T) <= radius + orad if len(oc) else np.zeros(0, bool)
        keep_r = pmath.hypot(*(rc - centre_xy).T) <= radius + rrad if len(rc) else np.zeros(0, bool)
        return self.select(keep_o, keep_r)

    def objects_in_frame(self, T_global_to_frame: np.ndarray):
        """Boxes, cylinders and spheres moved into another frame by a yaw-only rigid transform.

        ``T_global_to_frame`` (4, 4) must rotate about z only (our ego never
        pitches or rolls); its z translation may be anything. Returns
        (boxes, cylinders, spheres) arrays in the new frame.
        """
        T = np.asarray(T_global_to_frame, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError(f"T_global_to_frame: expected shape (4, 4), got {T.shape}")
        R = T[:3, :3]
        if not (np.allclose(R[2], [0, 0, 1], atol=1e-9) and np.allclose(R[:, 2], [0, 0, 1], atol=1e-9)):
            raise ValueError("T_global_to_frame: only rotations about z are supported")
        c, s = R[0, 0], R[1, 0]

        def move_xy(xy):
            return pmath.rotate_rows(xy, R[:2, :2]) + T[:2, 3]

        boxes = self.boxes.copy()
        boxes[:, :2] = move_xy(boxes[:, :2])
        boxes[:, 2] += T[2, 3]
        cos_b, sin_b = boxes[:, 6].copy(), boxes[:, 7].copy()
        boxes[:, 6] = c * cos_b - s * sin_b     # cos(yaw + dyaw)
        boxes[:, 7] = s * cos_b + c * sin_b     # sin(yaw + dyaw)
        cyl = self.cylinders.copy()
        cyl[:, :2] = move_xy(cyl[:, :2])
        cyl[:, 2:4] += T[2, 3]
        sph = self.spheres.copy()
        sph[:, :2] = move_xy(sph[:, :2])
        sph[:, 2] += T[2, 3]
        return boxes, cyl, sph

    # -------------------------------------------------------------- merging
    @staticmethod
    def concat(first: "PrimitiveSet", second: "PrimitiveSet") -> "PrimitiveSet":
        """All primitives of both sets; the default ground of ``first`` is kept.

        Rectangles of ``second`` come after (so they win over) those of ``first``.
        """
        def blocks(ps):
            # Each attribute cut into its five type blocks: boxes, cyls, spheres, rects, default.
            nb, nc, ns, ng = ps.counts
            edges = np.cumsum([0, nb, nc, ns, ng, 1])
            return [[a[edges[t]:edges[t + 1]] for t in range(5)]
                    for a in (ps.raw, ps.inst, ps.rgb, ps.pattern)]

        a_blocks, b_blocks = blocks(first), blocks(second)
        attrs = []
        for a, b in zip(a_blocks, b_blocks):
            attrs.append(np.concatenate([a[0], b[0], a[1], b[1], a[2], b[2], a[3], b[3], a[4]]))
        return PrimitiveSet(np.concatenate([first.boxes, second.boxes]),
                            np.concatenate([first.cylinders, second.cylinders]),
                            np.concatenate([first.spheres, second.spheres]),
                            np.concatenate([first.rects, second.rects]), *attrs)


class PrimitiveBuilder:
    """Collects primitives one by one; ``build()`` returns the PrimitiveSet.

    ``rgb`` is an albedo triple in 0..1, ``pattern`` a key of ``PATTERNS``.
    """

    def __init__(self):
        self._geom = {"box": [], "cyl": [], "sph": [], "rect": []}
        self._attr = {"box": [], "cyl": [], "sph": [], "rect": []}
        self._default = (27, -1, (0.35, 0.45, 0.25), PATTERNS["grass"])   # flat.terrain

    def _add(self, kind, geom, raw, inst, rgb, pattern):
        if pattern not in PATTERNS:
            raise ValueError(f"unknown texture pattern {pattern!r}; choose from {sorted(PATTERNS)}")
        if not 0 <= int(raw) <= 31:
            raise ValueError(f"raw lidarseg index {raw} is outside 0..31")
        self._geom[kind].append(np.asarray(geom, dtype=np.float64))
        self._attr[kind].append((int(raw), int(inst), tuple(float(v) for v in rgb),
                                 PATTERNS[pattern]))

    def box(self, center, half, yaw, raw, inst=-1, rgb=(0.5, 0.5, 0.5), pattern="plain"):
        """A box with centre (3,), half sizes (hx along its heading, hy, hz) and yaw."""
        if min(half) <= 0:
            raise ValueError(f"box half sizes must be positive, got {half}")
        self._add("box", [*center, *half, pmath.cos(yaw), pmath.sin(yaw)], raw, inst, rgb, pattern)

    def cylinder(self, cx, cy, z0, z1, r, raw, inst=-1, rgb=(0.5, 0.5, 0.5), pattern="plain"):
        if not (z1 > z0 and r > 0):
            raise ValueError(f"cylinder needs z1 > z0 and r > 0, got z0={z0}, z1={z1}, r={r}")
        self._add("cyl", [cx, cy, z0, z1, r], raw, inst, rgb, pattern)

    def sphere(self, center, r, raw, inst=-1, rgb=(0.5, 0.5, 0.5), pattern="plain"):
        if r <= 0:
            raise ValueError(f"sphere radius must be positive, got {r}")
        self._add("sph", [*center, r], raw, inst, rgb, pattern)

    def rect(self, xmin, ymin, xmax, ymax, raw, rgb=(0.5, 0.5, 0.5), pattern="plain"):
        if not (xmax > xmin and ymax > ymin):
            raise ValueError(f"empty ground rectangle [{xmin}, {ymin}, {xmax}, {ymax}]")
        self._add("rect", [xmin, ymin, xmax, ymax], raw, -1, rgb, pattern)

    def default_ground(self, raw, rgb, pattern):
        self._default = (int(raw), -1, tuple(rgb), PATTERNS[pattern])

    def build(self) -> PrimitiveSet:
        cols = {"box": 8, "cyl": 5, "sph": 4, "rect": 4}
        geom = {k: (np.stack(v) if v else np.zeros((0, cols[k]))) for k, v in self._geom.items()}
        attrs = [a for k in ("box", "cyl", "sph", "rect") for a in self._attr[k]] + [self._default]
        raw = np.array([a[0] for a in attrs], dtype=np.uint8)
        inst = np.array([a[1] for a in attrs], dtype=np.int64)
        rgb = np.array([a[2] for a in attrs], dtype=np.float32).reshape(-1, 3)
        pattern = np.array([a[3] for a in attrs], dtype=np.int16)
        return PrimitiveSet(geom["box"], geom["cyl"], geom["sph"], geom["rect"], raw, inst, rgb,
                            pattern)
