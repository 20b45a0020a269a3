"""Render voxel Gaussians into a sample's cameras: semantic ids, depth and alpha per camera.

The cameras of sample ``token`` come from the data set's nuScenes tables, exactly as
``TinyDataset.cameras`` and the 2D labels (``labels2d.labels_for_sample``) build them:
for each of the six CAMERA_NAMES, K from its calibrated_sensor, the image size and file
from its keyframe sample_data, and

    cam_to_ego = inv(E_lidar) E_cam C_cam      (E: ego -> global at that sensor's time,
                                                C: camera -> ego, its calibrated_sensor)

i.e. the camera in the ego frame of the LIDAR_TOP keyframe, the frame of the Occ3D grid
(DESIGN.md §4). The stored image size is used, with no resizing, so the overlay lies
on the real picture pixel for pixel.

Per camera v, with viewmat = inv(cam_to_ego) (OpenCV camera: x right, y down, z fwd),
``rwref.splat.render.render`` gives Eq. 4-5's S (H, W, 18), D (H, W) and alpha (H, W)
of the voxel Gaussians (``voxel_gaussians``), composited over the one-hot free
background. This module turns them into

    semantic(p) = argmax_c S_c(p)                     uint8 in 0..17 (17 = free)
    depth(p)    = D(p) / alpha(p)  if alpha(p) >= 0.5, else 0 (no depth)
    alpha(p)    = 1 - T_final(p)

D is accumulated and not normalised (sum_i w_i z_i, z_i the camera z of Gaussian i),
so at a pixel half covered it is half the surface's depth; dividing by alpha = sum_i w_i
gives the expected camera z of the surface the ray stops on, which is what a depth
picture should show. Below alpha 0.5 the ray mostly passes (the semantic argmax is free
there too unless one class holds more weight than T_final) and the ratio is noise.

``near`` = 0.1 m, the 2D labels' ``min_depth``: a voxel centre closer to a camera
than that would be splatted over the whole image (camera z in the denominator).
Voxels behind a camera are culled by the projection (z < near).
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from ..data.recording import CAMERA_NAMES
from ..data.transforms import compose, invert_transform
from ..core.checks import check_array
from ..splat.backend import resolve_backend
from ..splat.render import render
from .voxel_gaussians import VoxelGaussians, background

__all__ = ["SampleRig", "CameraRender", "sample_rig", "render_camera", "render_cameras",
           "DEPTH_ALPHA_MIN", "NEAR"]

DEPTH_ALPHA_MIN = 0.5     # depth is reported where the ray stops with probability >= 1/2
NEAR = 0.1                # m: the 2D labels' min_depth


class SampleRig(NamedTuple):
    names: tuple             # V camera channels, CAMERA_NAMES order
    K: np.ndarray            # (V, 3, 3) intrinsics at the stored image size
    cam_to_ego: np.ndarray   # (V, 4, 4) camera -> ego frame of the LIDAR_TOP keyframe
    hw: tuple                # V (H, W) stored image sizes
    images: tuple            # V image file paths


class CameraRender(NamedTuple):
    semantic: np.ndarray     # (H, W) uint8 class ids, 17 = free
    depth: np.ndarray        # (H, W) float32 metres (camera z), 0 = no depth
    alpha: np.ndarray        # (H, W) float32 in [0, 1]
    in_view: int             # Gaussians the projection kept (z in range, box on the image)


def sample_rig(data_root, token: str) -> SampleRig:
    """The six cameras of sample ``token`` of a data set folder (see the module docstring).
    Raises ValueError naming the folder or the token."""
    from ..data.dataset import detect_version
    from ..data.nuscenes_tables import NuScenesDB
    root = os.fspath(data_root)
    if not os.path.isdir(root):
        raise ValueError(f"--data {root}: not a folder")
    db = NuScenesDB(root, detect_version(root))
    try:
        db.get("sample", token)
    except ValueError:
        raise ValueError(f"--token {token!r}: no such sample in {root} "
                         f"({len(db.tables['sample'])} samples)") from None
    lidar = db.sample_data_for(token, "LIDAR_TOP")
    lidar_e2g_inv = invert_transform(db.ego_to_global(lidar))
    Ks, c2e, hws, paths = [], [], [], []
    for ch in CAMERA_NAMES:
        sd = db.sample_data_for(token, ch)
        Ks.append(db.camera_intrinsic(sd))
        c2e.append(compose(lidar_e2g_inv, db.ego_to_global(sd), db.sensor_to_ego(sd)))
        hws.append((int(sd.height), int(sd.width)))
        paths.append(db.path(sd))
    return SampleRig(tuple(CAMERA_NAMES), np.stack(Ks), np.stack(c2e), tuple(hws), tuple(paths))


def render_camera(g: VoxelGaussians, K: np.ndarray, cam_to_ego: np.ndarray, hw: tuple,
                  backend: str = "numba", near: float = NEAR) -> CameraRender:
    """Render the Gaussians ``g`` into one camera: K (3, 3), cam_to_ego (4, 4), hw (H, W)."""
    be = resolve_backend(backend)          # a bad name is refused before any work
    check_array("K", K, (3, 3))
    check_array("cam_to_ego", cam_to_ego, (4, 4))
    H, W = int(hw[0]), int(hw[1])
    if H <= 0 or W <= 0:
        raise ValueError(f"hw: expected a positive image size, got {hw}")
    dt = g.means.dtype
    viewmat = invert_transform(np.asarray(cam_to_ego, np.float64))
    out, cache = render(g.means, g.quats, g.scales, g.opacities, g.colors,
                        viewmat[None], np.asarray(K, np.float64)[None], W, H,
                        background(dt), backend=be, near=near)
    alpha = out.alpha[0].astype(np.float32)
    # argmax takes the first of equal channels: a class before free at an exact tie
    semantic = np.argmax(out.semantic[0], axis=-1).astype(np.uint8)
    hit = alpha >= DEPTH_ALPHA_MIN
    depth = np.zeros((H, W), np.float32)
    depth[hit] = out.depth[0][hit] / alpha[hit]
    return CameraRender(semantic, depth, alpha, int(np.count_nonzero(cache.projection[0].valid)))


def render_cameras(g: VoxelGaussians, rig: SampleRig, backend: str = "numba",
                   near: float = NEAR, progress: bool = False) -> list:
    """``render_camera`` for every camera of ``rig`` -> V CameraRender, in rig order."""
    from tqdm import tqdm
    V = len(rig.names)
    check_array("rig.K", rig.K, (V, 3, 3))
    check_array("rig.cam_to_ego", rig.cam_to_ego, (V, 4, 4))
    if len(rig.hw) != V:
        raise ValueError(f"rig.hw: expected {V} image sizes, got {len(rig.hw)}")
    return [render_camera(g, rig.K[v], rig.cam_to_ego[v], rig.hw[v], backend, near)
            for v in tqdm(range(V), desc="render occ", unit="camera", disable=not progress)]
