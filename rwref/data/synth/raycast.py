"""Exact ray casting against the analytic primitives (``primitives.py``).

A ray is o + t d with a unit direction d and t in (T_MIN, t_max). For every ray
we return the first hit: its distance t, the global primitive index p (-1 when
nothing is hit), and the outward surface normal n at the hit. ``cast_rays``
then looks up the raw lidarseg class, the Occ3D class and the instance id.

Hit tests (all closed form):
* ground plane z = 0: t = -o_z / d_z when d_z < 0 and o_z > 0; the label is the
  last ground rectangle containing (x, y) (half-open [min, max)), else the
  default ground. n = (0, 0, 1).
* yawed box: move the ray into the box frame (rotate by -yaw about the centre)
  and intersect the three slabs |x_a| <= h_a ("slab method"):
  t_near = max_a min(t1_a, t2_a), t_far = min_a max(t1_a, t2_a); hit if
  t_near <= t_far and t_near > T_MIN. The normal is the axis that set t_near,
  pointing against the ray, rotated back.
* vertical cylinder: the side from |p_xy + t d_xy - c_xy|^2 = r^2 (the smaller
  root, inside z0 <= z <= z1), and the two caps as planes. A ray starting
  inside a primitive does not see it (its entry root is behind the origin).
* sphere: |p + t d - c|^2 = r^2, the smaller root.

Ties (two primitives at exactly the same t) go to the smaller global index
(boxes before cylinders before spheres before the ground), in both backends.

Speed-up (exact, Numba kernel only): each ray walks a "visiting list" of the
volume primitives, nearest-first by a lower bound of their distance from the
list's reference point ref, key_p = max(0, |c_p - ref| - rho_p) (bird's-eye
bounding circle (c_p, rho_p)), and stops as soon as key_p - |o_xy - ref| >= its
best t so far: by the triangle inequality no later primitive can be nearer.
An upward ray (d_z > 0) also stops once it is above the highest primitive top
z_max, i.e. for t >= (z_max - o_z) / d_z. Rays that share an origin (each
camera, the LiDAR) get one list per azimuth sector of 2 pi / num_bins seen from
that origin, holding only the primitives whose bounding circle reaches into
the sector; a ray walks the list of its own sector (it cannot hit anything
outside it, so this is exact too). Other rays share one list of everything.

``raycast_numba`` (parallel over rays) and ``raycast_numpy`` (vectorised over
rays x primitives, the one to read) have the same signature and results.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from ...core.backend import backend_name
from .. import pmath
from ..classes import DEFAULT_MERGE_LUT, FREE
from .primitives import PrimitiveSet

__all__ = ["RayHits", "cast_rays", "raycast_numba", "raycast_numpy", "visit_lists", "T_MIN"]

T_MIN = 1e-6      # hits closer than this are ignored (a ray never sees its own start)
_EPS = 1e-12      # |d_a| below this counts as parallel to a slab / cap


class RayHits(NamedTuple):
    t: np.ndarray        # (R,) float64 hit distance, inf where no hit
    prim: np.ndarray     # (R,) int64 global primitive index, -1 where no hit
    normal: np.ndarray   # (R, 3) float64 unit outward normal, 0 where no hit
    raw: np.ndarray      # (R,) uint8 raw lidarseg index, 0 where no hit
    occ: np.ndarray      # (R,) uint8 Occ3D class, 17 (free) where no hit
    inst: np.ndarray     # (R,) int64 annotated instance id, -1 for scenery / no hit

    @property
    def hit(self) -> np.ndarray:
        return self.prim >= 0


def _sector_lists(centres, radii, ref_xy, num_bins):
    """Azimuth-sector lists around one origin: (list_start (B+1,), list_prim (M,), list_key (M,))."""
    dist = pmath.hypot(centres[:, 0] - ref_xy[0], centres[:, 1] - ref_xy[1])
    keys = np.maximum(0.0, dist - radii)
    order = np.lexsort((np.arange(len(keys)), keys))          # by key, then by index
    if num_bins == 1 or len(order) == 0:     # one list (or num_bins empty ones)
        start = np.full(num_bins + 1, len(order), np.int64)
        start[0] = 0
        return start, order.astype(np.int64), keys[order]
    width = 2 * np.pi / num_bins
    phi = pmath.arctan2(centres[order, 1] - ref_xy[1], centres[order, 0] - ref_xy[0])
    d_o, r_o = dist[order], radii[order]
    # Half-width of the sector the bounding circle subtends (padded); all bins if it holds ref.
    half = np.where(d_o > r_o, pmath.arcsin(np.clip(r_o / np.maximum(d_o, 1e-12), 0, 1)) + 1e-6, np.pi)
    b0 = np.floor((phi - half + np.pi) / width).astype(np.int64)
    span = np.minimum(np.floor((phi + half + np.pi) / width).astype(np.int64) - b0 + 1, num_bins)
    entry = np.repeat(np.arange(len(order)), span)             # rank in the nearest-first order
    first = np.repeat(np.cumsum(span) - span, span)
    bins = np.mod(np.repeat(b0, span) + np.arange(len(entry)) - first, num_bins)
    by_bin = np.lexsort((entry, bins))                          # bin-major, nearest first
    list_start = np.concatenate([[0], np.cumsum(np.bincount(bins, minlength=num_bins))])
    return list_start.astype(np.int64), order[entry[by_bin]].astype(np.int64), keys[order][entry[by_bin]]


def visit_lists(prims: PrimitiveSet, origins, dirs, num_bins: int = 1024, max_origins: int = 16):
    """The visiting lists of rays (origins (R, 3), dirs (R, 3)); see the module docstring.

    If the rays start from at most ``max_origins`` distinct points, each point
    gets ``num_bins`` azimuth sectors; otherwise one list around the rays'
    mean start holds every primitive. Returns ray_list (R,) int64 (each ray's
    list), list_start (L + 1,) int64 (CSR offsets), list_prim (M,) int64 global
    indices, list_key (M,) float64 (ascending within each list), list_ref (L, 2)
    the lists' reference points, and z_max (the highest top; -inf if none).
    """
    R = len(origins)
    centres, radii, _, z_high = prims.object_bounds()
    z_max = float(z_high.max()) if len(z_high) else -np.inf
    # Group the rays by origin. Rays come in runs (one camera after another), so find the
    # runs first: np.unique over all R rows would sort them, which is slow.
    run_start = np.flatnonzero(np.r_[True, np.any(origins[1:] != origins[:-1], axis=1)]) if R else []
    if R == 0 or len(run_start) > 4 * max_origins:
        points = np.zeros((max_origins + 1, 3))
    else:
        points, run_group = np.unique(origins[run_start], axis=0, return_inverse=True)
        group = np.repeat(run_group.reshape(-1), np.diff(np.r_[run_start, R]))
    if R == 0 or len(points) > max_origins:
        ref = origins[:, :2].mean(axis=0) if R else np.zeros(2)
        start, items, keys = _sector_lists(centres, radii, ref, 1)
        return np.zeros(R, np.int64), start, items, keys, ref[None].copy(), z_max
    width = 2 * np.pi / num_bins
    ray_phi = pmath.arctan2(dirs[:, 1], dirs[:, 0])
    ray_bin = np.mod(np.floor((ray_phi + np.pi) / width).astype(np.int64), num_bins)
    starts, items, keys = [np.zeros(1, np.int64)], [], []
    for g, point in enumerate(points):
        st, it, ky = _sector_lists(centres, radii, point[:2], num_bins)
        starts.append(st[1:] + starts[-1][-1])
        items.append(it)
        keys.append(ky)
    list_ref = np.repeat(points[:, :2], num_bins, axis=0)
    return (group * num_bins + ray_bin, np.concatenate(starts), np.concatenate(items),
            np.concatenate(keys), list_ref, z_max)


# ----------------------------------------------------------------------------- Numba kernel

@njit(cache=True)
def _slab(o, d, h, tnear, tfar, axis, a):
    """One slab |x| <= h of the box test; returns (tnear, tfar, axis, still_possible)."""
    if abs(d) < _EPS:
        return tnear, tfar, axis, abs(o) <= h
    t1 = (-h - o) / d
    t2 = (h - o) / d
    if t1 > t2:
        t1, t2 = t2, t1
    if t1 > tnear:
        tnear = t1
        axis = a
    if t2 < tfar:
        tfar = t2
    return tnear, tfar, axis, True


@njit(cache=True)
def _hit_box(ox, oy, oz, dx, dy, dz, b):
    c, s = b[6], b[7]
    px, py = ox - b[0], oy - b[1]
    l0, l1, l2 = c * px + s * py, -s * px + c * py, oz - b[2]
    e0, e1, e2 = c * dx + s * dy, -s * dx + c * dy, dz
    tnear, tfar, axis = -np.inf, np.inf, -1
    tnear, tfar, axis, ok0 = _slab(l0, e0, b[3], tnear, tfar, axis, 0)
    tnear, tfar, axis, ok1 = _slab(l1, e1, b[4], tnear, tfar, axis, 1)
    tnear, tfar, axis, ok2 = _slab(l2, e2, b[5], tnear, tfar, axis, 2)
    if not (ok0 and ok1 and ok2) or tnear > tfar or tnear <= T_MIN:
        return np.inf, 0.0, 0.0, 0.0
    n0 = n1 = n2 = 0.0
    if axis == 0:
        n0 = -1.0 if e0 > 0 else 1.0
    elif axis == 1:
        n1 = -1.0 if e1 > 0 else 1.0
    else:
        n2 = -1.0 if e2 > 0 else 1.0
    return tnear, c * n0 - s * n1, s * n0 + c * n1, n2


@njit(cache=True)
def _hit_cylinder(ox, oy, oz, dx, dy, dz, cy):
    px, py = ox - cy[0], oy - cy[1]
    z0, z1, r = cy[2], cy[3], cy[4]
    best, n0, n1, n2 = np.inf, 0.0, 0.0, 0.0
    a = dx * dx + dy * dy
    if a > _EPS:
        b = px * dx + py * dy
        cc = px * px + py * py - r * r
        disc = b * b - a * cc
        if disc >= 0.0:
            t = (-b - math.sqrt(disc)) / a
            if t > T_MIN:
                z = oz + t * dz
                if z0 <= z and z <= z1:
                    best, n0, n1 = t, (px + t * dx) / r, (py + t * dy) / r
    if dz < -_EPS and oz > z1:
        t = (z1 - oz) / dz
        qx, qy = px + t * dx, py + t * dy
        if qx * qx + qy * qy <= r * r and t > T_MIN and t < best:
            best, n0, n1, n2 = t, 0.0, 0.0, 1.0
    if dz > _EPS and oz < z0:
        t = (z0 - oz) / dz
        qx, qy = px + t * dx, py + t * dy
        if qx * qx + qy * qy <= r * r and t > T_MIN and t < best:
            best, n0, n1, n2 = t, 0.0, 0.0, -1.0
    return best, n0, n1, n2


@njit(cache=True)
def _hit_sphere(ox, oy, oz, dx, dy, dz, sp):
    px, py, pz, r = ox - sp[0], oy - sp[1], oz - sp[2], sp[3]
    b = px * dx + py * dy + pz * dz
    cc = px * px + py * py + pz * pz - r * r
    disc = b * b - cc
    if disc < 0.0:
        return np.inf, 0.0, 0.0, 0.0
    t = -b - math.sqrt(disc)
    if t <= T_MIN:
        return np.inf, 0.0, 0.0, 0.0
    return t, (px + t * dx) / r, (py + t * dy) / r, (pz + t * dz) / r


@njit(cache=True)
def _ground_label(x, y, rects, first_rect):
    """Global index of the last rectangle containing (x, y), else the default ground."""
    for k in range(rects.shape[0] - 1, -1, -1):
        if rects[k, 0] <= x and x < rects[k, 2] and rects[k, 1] <= y and y < rects[k, 3]:
            return first_rect + k
    return first_rect + rects.shape[0]


@njit(parallel=True, cache=True)
def raycast_numba(origins, dirs, t_max, boxes, cylinders, spheres, rects, ray_list, list_start,
                  list_prim, list_key, list_ref, z_max):
    """First hits of R rays; see the module docstring. Returns (t, prim, normal)."""
    R = origins.shape[0]
    nb, nc, ns = boxes.shape[0], cylinders.shape[0], spheres.shape[0]
    first_rect = nb + nc + ns
    t_out = np.full(R, np.inf)
    prim_out = np.full(R, -1, dtype=np.int64)
    n_out = np.zeros((R, 3))
    for r in prange(R):
        ox, oy, oz = origins[r, 0], origins[r, 1], origins[r, 2]
        dx, dy, dz = dirs[r, 0], dirs[r, 1], dirs[r, 2]
        tbest, prim, n0, n1, n2 = t_max[r], -1, 0.0, 0.0, 0.0
        if dz < -_EPS and oz > 0.0:
            tg = -oz / dz
            if tg > T_MIN and tg < tbest:
                tbest, n0, n1, n2 = tg, 0.0, 0.0, 1.0
                prim = _ground_label(ox + tg * dx, oy + tg * dy, rects, first_rect)
        t_stop = tbest
        if dz > _EPS:
            t_stop = min(t_stop, (z_max - oz) / dz)
        lst = ray_list[r]
        shift = math.sqrt((ox - list_ref[lst, 0]) ** 2 + (oy - list_ref[lst, 1]) ** 2)
        for k in range(list_start[lst], list_start[lst + 1]):
            if list_key[k] - shift >= t_stop:
                break
            p = list_prim[k]
            if p < nb:
                t, m0, m1, m2 = _hit_box(ox, oy, oz, dx, dy, dz, boxes[p])
            elif p < nb + nc:
                t, m0, m1, m2 = _hit_cylinder(ox, oy, oz, dx, dy, dz, cylinders[p - nb])
            else:
                t, m0, m1, m2 = _hit_sphere(ox, oy, oz, dx, dy, dz, spheres[p - nb - nc])
            if t < tbest or (t == tbest and p < prim):    # ties: the smaller index
                tbest, prim, n0, n1, n2 = t, p, m0, m1, m2
                t_stop = min(t_stop, tbest)
        if prim >= 0:
            t_out[r] = tbest
            prim_out[r] = prim
            n_out[r, 0], n_out[r, 1], n_out[r, 2] = n0, n1, n2
    return t_out, prim_out, n_out


# ----------------------------------------------------------------------------- NumPy twin

def _box_hits_numpy(o, d, boxes):
    """(R, Nb) hit distances (inf = miss) and (R, Nb, 3) normals for all ray/box pairs."""
    c, s = boxes[None, :, 6], boxes[None, :, 7]
    px, py = o[:, None, 0] - boxes[None, :, 0], o[:, None, 1] - boxes[None, :, 1]
    dx, dy = d[:, None, 0], d[:, None, 1]
    lo = np.stack([c * px + s * py, -s * px + c * py,
                   np.broadcast_to(o[:, None, 2] - boxes[None, :, 2], px.shape)], axis=-1)
    ld = np.stack([c * dx + s * dy, -s * dx + c * dy, np.broadcast_to(d[:, None, 2], px.shape)],
                  axis=-1)
    h = boxes[None, :, 3:6]
    parallel = np.abs(ld) < _EPS
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-h - lo) / ld, (h - lo) / ld
    t_lo = np.where(parallel, -np.inf, np.minimum(t1, t2))
    t_hi = np.where(parallel, np.inf, np.maximum(t1, t2))
    blocked = (parallel & (np.abs(lo) > h)).any(axis=-1)
    axis = np.argmax(t_lo, axis=-1)
    tnear, tfar = t_lo.max(axis=-1), t_hi.min(axis=-1)
    hit = ~blocked & (tnear <= tfar) & (tnear > T_MIN)
    e_axis = np.take_along_axis(ld, axis[..., None], axis=-1)[..., 0]
    sign = np.where(e_axis > 0, -1.0, 1.0)
    nl = np.zeros(ld.shape)
    np.put_along_axis(nl, axis[..., None], sign[..., None], axis=-1)
    normal = np.stack([c * nl[..., 0] - s * nl[..., 1], s * nl[..., 0] + c * nl[..., 1],
                       nl[..., 2]], axis=-1)
    return np.where(hit, tnear, np.inf), np.where(hit[..., None], normal, 0.0)


def _cylinder_hits_numpy(o, d, cyl):
    px, py = o[:, None, 0] - cyl[None, :, 0], o[:, None, 1] - cyl[None, :, 1]
    z0, z1, r = cyl[None, :, 2], cyl[None, :, 3], cyl[None, :, 4]
    oz = o[:, None, 2]
    dx, dy, dz = d[:, None, 0], d[:, None, 1], d[:, None, 2]
    a = dx * dx + dy * dy
    b = px * dx + py * dy
    cc = px * px + py * py - r * r
    disc = b * b - a * cc
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
        z = oz + t_side * dz
        side = (a > _EPS) & (disc >= 0) & (t_side > T_MIN) & (z0 <= z) & (z <= z1)
        best = np.where(side, t_side, np.inf)
        normal = np.stack([(px + t_side * dx) / r, (py + t_side * dy) / r,
                           np.zeros_like(px)], axis=-1)
        normal = np.where(side[..., None], normal, 0.0)
        for plane, cond, nz in ((z1, (dz < -_EPS) & (oz > z1), 1.0),
                                (z0, (dz > _EPS) & (oz < z0), -1.0)):
            t = (plane - oz) / dz
            qx, qy = px + t * dx, py + t * dy
            cap = cond & (qx * qx + qy * qy <= r * r) & (t > T_MIN) & (t < best)
            best = np.where(cap, t, best)
            normal = np.where(cap[..., None], np.array([0.0, 0.0, nz]), normal)
    return best, normal


def _sphere_hits_numpy(o, d, sph):
    p = o[:, None, :] - sph[None, :, :3]
    r = sph[None, :, 3]
    b = p[..., 0] * d[:, None, 0] + p[..., 1] * d[:, None, 1] + p[..., 2] * d[:, None, 2]
    cc = p[..., 0] * p[..., 0] + p[..., 1] * p[..., 1] + p[..., 2] * p[..., 2] - r * r
    disc = b * b - cc
    t = -b - np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0) & (t > T_MIN)
    normal = (p + t[..., None] * d[:, None, :]) / r[..., None]
    return np.where(hit, t, np.inf), np.where(hit[..., None], normal, 0.0)


def _ground_labels_numpy(x, y, rects, first_rect):
    inside = ((rects[None, :, 0] <= x[:, None]) & (x[:, None] < rects[None, :, 2])
              & (rects[None, :, 1] <= y[:, None]) & (y[:, None] < rects[None, :, 3]))
    ng = rects.shape[0]
    last = ng - 1 - np.argmax(inside[:, ::-1], axis=1) if ng else np.zeros(len(x), np.int64)
    return np.where(inside.any(axis=1), first_rect + last, first_rect + ng).astype(np.int64)


def raycast_numpy(origins, dirs, t_max, boxes, cylinders, spheres, rects, ray_list, list_start,
                  list_prim, list_key, list_ref, z_max):
    """The NumPy twin of ``raycast_numba``: test every ray against every primitive.

    The visiting lists and ``z_max`` only drive the kernel's early
    exit, which never changes the answer, so the twin does not need them.
    """
    R = origins.shape[0]
    first_rect = boxes.shape[0] + cylinders.shape[0] + spheres.shape[0]
    tb, nbx = _box_hits_numpy(origins, dirs, boxes)
    tc, ncy = _cylinder_hits_numpy(origins, dirs, cylinders)
    ts, nsp = _sphere_hits_numpy(origins, dirs, spheres)
    oz, dz = origins[:, 2], dirs[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = -oz / dz
    ground = (dz < -_EPS) & (oz > 0.0) & (tg > T_MIN)
    tg = np.where(ground, tg, np.inf)
    # Columns in global index order, the ground last: argmin's first minimum = the smaller index.
    t_all = np.concatenate([tb, tc, ts, tg[:, None]], axis=1)
    n_all = np.concatenate([nbx, ncy, nsp, np.broadcast_to([0.0, 0.0, 1.0], (R, 1, 3))], axis=1)
    k = np.argmin(t_all, axis=1)
    t = t_all[np.arange(R), k]
    hit = t < t_max
    with np.errstate(invalid="ignore"):          # inf * 0 where the ground is not hit
        gx, gy = origins[:, 0] + tg * dirs[:, 0], origins[:, 1] + tg * dirs[:, 1]
    g_label = _ground_labels_numpy(np.where(ground, gx, 0.0), np.where(ground, gy, 0.0), rects,
                                   first_rect)
    prim = np.where(k == first_rect, g_label, k)
    return (np.where(hit, t, np.inf), np.where(hit, prim, -1).astype(np.int64),
            np.where(hit[:, None], n_all[np.arange(R), k], 0.0))


# ----------------------------------------------------------------------------- public entry

def cast_rays(origins: np.ndarray, dirs: np.ndarray, prims: PrimitiveSet, t_max=np.inf,
              backend: str = "auto", chunk: int = 4096, num_bins: int = 1024) -> RayHits:
    """First hits of rays o + t d against ``prims``.

    origins (R, 3), dirs (R, 3) unit vectors, t_max scalar or (R,); returns RayHits.
    """
    origins = np.ascontiguousarray(origins, dtype=np.float64)
    dirs = np.ascontiguousarray(dirs, dtype=np.float64)
    if origins.ndim != 2 or origins.shape[1] != 3 or dirs.shape != origins.shape:
        raise ValueError(f"origins/dirs: expected two (R, 3) arrays, got {origins.shape} and "
                         f"{dirs.shape}")
    if not (np.all(np.isfinite(origins)) and np.all(np.isfinite(dirs))):
        raise ValueError("origins/dirs: non-finite values")
    if len(dirs) and np.max(np.abs(np.einsum("ij,ij->i", dirs, dirs) - 1.0)) > 1e-6:
        raise ValueError("dirs: ray directions must be unit vectors")
    R = len(origins)
    t_max = np.broadcast_to(np.asarray(t_max, dtype=np.float64), (R,)).copy()
    ray_list, list_start, list_prim, list_key, list_ref, z_max = visit_lists(prims, origins, dirs,
                                                                             num_bins)
    # The kernel does no bounds checks: make sure every ray's list exists.
    if R and not (ray_list.min() >= 0 and ray_list.max() + 1 < len(list_start) == len(list_ref) + 1):
        raise AssertionError("visit_lists: inconsistent visiting lists")
    args = (prims.boxes, prims.cylinders, prims.spheres, prims.rects, ray_list, list_start,
            list_prim, list_key, list_ref, z_max)
    if backend_name(backend) == "numba":
        t, prim, normal = raycast_numba(origins, dirs, t_max, *args)
    else:
        # Chunks keep the (rays x primitives) arrays of the twin small.
        step = max(1, min(chunk, 2_000_000 // max(1, prims.num_objects)))
        parts = [raycast_numpy(origins[i:i + step], dirs[i:i + step], t_max[i:i + step], *args[:4],
                               ray_list[i:i + step], *args[5:])
                 for i in range(0, R, step)] or [(np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)))]
        t, prim, normal = (np.concatenate(x) for x in zip(*parts))
    hit = prim >= 0
    safe = np.where(hit, prim, 0)
    raw = np.where(hit, prims.raw[safe], 0).astype(np.uint8)
    occ = np.where(hit, DEFAULT_MERGE_LUT[raw], FREE).astype(np.uint8)
    inst = np.where(hit, prims.inst[safe], -1).astype(np.int64)
    return RayHits(t, prim, normal, raw, occ, inst)
