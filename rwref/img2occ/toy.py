"""A toy scene small enough for gradient checks, reference outputs and quick demos.

A box-shaped voxel grid (e.g. 6 x 6 x 2 voxels of 1 m) holds a ground layer
(driveable surface, class 11) with a few random objects on it; V cameras stand
outside the grid on a circle, a few metres up, looking down at its centre. The
"LiDAR" labels are exact: each labelled pixel's ray is marched through the grid
(steps of 1/100 of a voxel) to the first occupied voxel, which gives its class
and camera depth; the images show the class colours (OCC3D_PALETTE) under a
height shading, with sky elsewhere, plus a little noise.

    scene = make_toy_scene(np.random.default_rng(0))
    inputs, targets = toy_inputs(scene, spec, dtype=np.float64)
    inputs = inputs._replace(previous=toy_previous_frame(0, spec))   # a stereo spec's input

Everything is plain NumPy and deterministic given the generator.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..data.classes import FREE, OCC3D_PALETTE
from .inputs import prepare_inputs, prepare_targets
from .model import ModelSpec

__all__ = ["ToyScene", "make_toy_scene", "toy_spec", "toy_inputs", "toy_rig", "toy_model",
           "toy_previous_frame"]


class ToyScene(NamedTuple):
    occ: np.ndarray          # (X, Y, Z) uint8 classes, 17 = free
    images: np.ndarray       # (V, H, W, 3) uint8
    K: np.ndarray            # (V, 3, 3)
    cam_to_ego: np.ndarray   # (V, 4, 4)
    sem2d: np.ndarray        # (V, H, W) uint8, 255 = unlabelled
    depth2d: np.ndarray      # (V, H, W) float32, 0 = unlabelled
    spec_grid: tuple         # (range_min, range_max, voxel_size)


def toy_spec(feat_channels=2, vox_channels=2, mlp_hidden=2, shape=(6, 6, 2), voxel_size=1.0,
             image_hw=(16, 20), num_cameras=2, depth_bins=5, depth_range=(6.0, 12.0)) -> ModelSpec:
    """A ModelSpec for a grid of ``shape`` voxels centred on the origin in x, y (z from 0).

    The default rig (``toy_rig``) sees the voxel centres between 5.4 and 10.2 m;
    5 depth bins of 1.5 m from 6 m leave the nearest voxels outside the range
    (zero evidence), so both branches of the lifting are exercised.
    """
    X, Y, Z = shape
    lo = (-X * voxel_size / 2, -Y * voxel_size / 2, 0.0)
    hi = (X * voxel_size / 2, Y * voxel_size / 2, Z * voxel_size)
    return ModelSpec(feat_channels, vox_channels, mlp_hidden, lo, hi, float(voxel_size),
                     tuple(image_hw), num_cameras, int(depth_bins), float(depth_range[0]),
                     float(depth_range[1]))


def toy_rig(spec: ModelSpec, distance: float = 7.0, height: float = 4.0, focal: float = 0.9,
            yaw0_deg: float = 180.0):
    """V cameras on a circle of ``distance`` around the grid centre, looking at it.

    Camera v sits at yaw0 + 360 v / V degrees (ego frame), ``height`` above the
    ground, and looks at the centre of the grid's bottom layer; fx = fy =
    focal * W, principal point at the image centre.
    Returns (K (V, 3, 3), cam_to_ego (V, 4, 4)).
    """
    H, W = spec.image_hw
    V = spec.num_cameras
    K = np.array([[focal * W, 0, W / 2.0], [0, focal * W, H / 2.0], [0, 0, 1.0]])
    lo, hi = np.asarray(spec.range_min), np.asarray(spec.range_max)
    target = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2] + spec.voxel_size / 2])
    c2e = np.zeros((V, 4, 4))
    for v in range(V):
        a = np.deg2rad(yaw0_deg + 360.0 * v / V)
        pos = target + np.array([distance * np.cos(a), distance * np.sin(a), height])
        fwd = (target - pos) / np.linalg.norm(target - pos)
        right = np.cross(fwd, [0.0, 0.0, 1.0])                   # OpenCV x: right
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)                              # OpenCV y: down
        c2e[v, :3, :3] = np.stack([right, down, fwd], axis=1)
        c2e[v, :3, 3] = pos
        c2e[v, 3, 3] = 1.0
    return np.repeat(K[None], V, axis=0), c2e


def _random_occupancy(rng, shape, n_objects):
    X, Y, Z = shape
    occ = np.full(shape, FREE, np.uint8)
    occ[:, :, 0] = 11                                  # driveable surface
    classes = [4, 1, 15, 16, 7]                        # car, barrier, manmade, vegetation, ped.
    for k in range(n_objects):
        x, y = rng.integers(0, X), rng.integers(0, Y)
        h = rng.integers(1, Z + 1)
        occ[x, y, 1 if Z > 1 else 0:h] = classes[k % len(classes)]
    return occ


def _march(occ, grid_lo, voxel, origins, dirs, t_min, t_max, step):
    """First occupied voxel along each ray in [t_min, t_max]: (t (R,), class (R,)); t = 0 if none."""
    R = origins.shape[0]
    shape = np.array(occ.shape)
    t_hit = np.zeros(R)
    cls = np.full(R, FREE, np.uint8)
    todo = np.ones(R, bool)
    for t in np.arange(t_min, t_max, step):
        p = origins + t * dirs
        ijk = np.floor((p - grid_lo) / voxel).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < shape), axis=1)
        c = np.full(R, FREE, np.uint8)
        ii = ijk[inside]
        c[inside] = occ[ii[:, 0], ii[:, 1], ii[:, 2]]
        hit = todo & (c != FREE)
        t_hit[hit] = t
        cls[hit] = c[hit]
        todo &= ~hit
        if not todo.any():
            break
    return t_hit, cls


def make_toy_scene(rng: np.random.Generator, spec: ModelSpec | None = None, n_objects: int = 4,
                   label_fraction: float = 0.5, **rig) -> ToyScene:
    """Random toy scene for ``spec`` (default ``toy_spec()``); see the module docstring."""
    spec = spec or toy_spec()
    grid = spec.grid
    occ = _random_occupancy(rng, grid.shape, n_objects)
    K, c2e = toy_rig(spec, **rig)
    H, W = spec.image_hw
    V = spec.num_cameras
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    images = np.zeros((V, H, W, 3), np.uint8)
    sem2d = np.full((V, H, W), 255, np.uint8)
    depth2d = np.zeros((V, H, W), np.float32)
    lo = np.asarray(grid.range_min)
    for v in range(V):
        d_cam = np.stack([(jj - K[v, 0, 2]) / K[v, 0, 0], (ii - K[v, 1, 2]) / K[v, 1, 1],
                          np.ones_like(jj)], axis=-1).reshape(-1, 3)
        d_ego = d_cam @ c2e[v, :3, :3].T
        norm = np.linalg.norm(d_ego, axis=1, keepdims=True)
        o = np.broadcast_to(c2e[v, :3, 3], d_ego.shape)
        centre = 0.5 * (lo + np.asarray(grid.range_max))
        reach = np.linalg.norm(np.asarray(grid.range_max) - lo) / 2     # half the diagonal
        dist = np.linalg.norm(c2e[v, :3, 3] - centre)
        t, cls = _march(occ, lo, grid.voxel_size, o, d_ego / norm, max(dist - reach, 0.0),
                        dist + reach, grid.voxel_size / 100)
        hit = cls != FREE
        z = (t / norm[:, 0])                                     # camera z of the hit
        pts = o + (t[:, None] * d_ego / norm)
        shade = np.clip(0.6 + 0.4 * pts[:, 2] / max(grid.range_max[2], 1e-6), 0.3, 1.0)
        rgb = np.where(hit[:, None], OCC3D_PALETTE[np.minimum(cls, FREE)] * shade[:, None],
                       np.array([135, 190, 235]))
        rgb = rgb + rng.normal(0, 4, rgb.shape)
        images[v] = np.clip(rgb, 0, 255).astype(np.uint8).reshape(H, W, 3)
        keep = hit & (rng.random(hit.shape) < label_fraction)
        sem2d[v].reshape(-1)[keep] = cls[keep]
        depth2d[v].reshape(-1)[keep] = z[keep]
    return ToyScene(occ, images, K, c2e, sem2d, depth2d,
                    (grid.range_min, grid.range_max, grid.voxel_size))


def toy_inputs(scene: ToyScene, spec: ModelSpec, dtype=np.float64):
    """(Img2OccInputs, Img2OccTargets) of a toy scene."""
    inputs = prepare_inputs(spec, scene.images, scene.K, scene.cam_to_ego, dtype)
    targets = prepare_targets(spec, scene.sem2d, scene.depth2d, scene.K, scene.cam_to_ego, dtype)
    return inputs, targets


def toy_previous_frame(seed: int, spec: ModelSpec, yaw_step_deg: float = -6.0,
                       yaw0_deg: float = 180.0, dtype=np.float64):
    """The previous keyframe of the toy scene of ``seed`` (``inputs.PreviousFrame``): the
    same occupancy (the generator of the same seed; the rig draws nothing) seen by the
    camera ring of ``yaw0_deg`` turned by ``yaw_step_deg``, a static ego (E_t = E_s = I).
    Its images carry their own noise. T_prev_from_cur from ``previous_frame.camera_motion``."""
    from .geometry import image_tensor
    from .inputs import PreviousFrame
    from .previous_frame import camera_motion
    _, c2e_cur = toy_rig(spec, yaw0_deg=yaw0_deg)
    prev = make_toy_scene(np.random.default_rng(seed), spec, yaw0_deg=yaw0_deg + yaw_step_deg)
    T = camera_motion(c2e_cur, prev.cam_to_ego, np.eye(4), np.eye(4))
    return PreviousFrame(image_tensor(prev.images, dtype), T)


def toy_model(seed: int, spec: ModelSpec | None = None, yaw0_deg: float | None = None):
    """(spec, model, inputs, targets, scene) in float64 with every parameter non-trivial.

    The model's usual initialisation zeroes the attribute MLP's output layer and
    sets the density bias to -2, the evidence prior's gain to 1 and the head's
    scale outputs to zero; here those get random values too (N(0, 0.3),
    N(-1, 0.5), U(0.5, 1.5), N(0, 0.3)), so that a gradient check or a reference
    case sees every path.
    The default ``spec`` is small (about 700 parameters). ``yaw0_deg`` turns the camera
    ring (``make_toy_scene``); the rig draws nothing, so the grid and the parameters stay
    those of the same seed.
    """
    from .model import Img2Occ
    spec = spec or toy_spec(feat_channels=1, vox_channels=2, mlp_hidden=2)
    rng = np.random.default_rng(seed)
    scene = make_toy_scene(rng, spec) if yaw0_deg is None else \
        make_toy_scene(rng, spec, yaw0_deg=yaw0_deg)
    inputs, targets = toy_inputs(scene, spec, np.float64)
    model = Img2Occ(rng, spec, np.float64)
    p = model.params
    p["anchors.mlp2.W"][...] = rng.normal(0, 0.3, p["anchors.mlp2.W"].shape)
    p["anchors.mlp2.b"][...] = rng.normal(0, 0.3, p["anchors.mlp2.b"].shape)
    p["head.out.b"][...] = rng.normal(-1, 0.5, p["head.out.b"].shape)
    p["prior_gain"][...] = rng.uniform(0.5, 1.5, 1)
    p["head.out.W"][18:] = rng.normal(0, 0.3, p["head.out.W"][18:].shape)   # per-anchor scales
    return spec, model, inputs, targets, scene
