"""Camera and voxel geometry of Img2Occ: voxel centres, projections, visibility.

Everything here is a constant of a sample (it depends on the rig and the grid,
never on learnable parameters), so nothing here has a backward.

Frames (DESIGN.md §4): the ego / occupancy frame has x forward, y left, z up and
the grid is indexed [x, y, z] with voxel centre ``min + (i + 0.5) * size``. A
camera frame is OpenCV (x right, y down, z forward). For camera v,

    p_cam = E_v p_ego,    E_v = inverse(cam_to_ego_v)   (the 4x4 viewmat)
    u = fx x / z + cx,    v = fy y / z + cy               (pixel centres at i + 0.5)

A feature map of stride s describes image pixels [s j, s j + s) with its pixel
j, so a point at image pixel coordinate (u, v) sits at (u / s, v / s) in the
feature map (the "align_corners=False" convention of bilinear resampling).

Visibility has two uses, with two definitions:

* lifting (``lifting_coords``): camera v sees voxel n when its centre is in
  front (z > near_lift = 0.1 m) and projects inside the rectangle of the
  feature map's pixel centres (``rwref.nn.bilinear.valid_coords``);
* rendering (``gaussian_frustum``): anchor n spawns a Gaussian for camera v
  when its centre is at least ``near`` (1 m) in front and projects inside the
  image enlarged by ``margin`` (10 %) of its size on every side. This is
  Scaffold-GS's view-frustum filtering of anchors. It keeps the huge
  projections of voxels inside the ego car out of the images and lets each
  camera project only its own ~1/5 of the anchors.

Shapes: points (N, 3) ego frame, cam_to_ego (V, 4, 4), K (V, 3, 3).
"""

from __future__ import annotations

import numpy as np

from ..config import GridConfig
from ..core.checks import check_array, check_shape

__all__ = ["voxel_centres", "viewmats_from_cam_to_ego", "camera_centres", "project_points",
           "backproject_pixels",
           "lifting_coords", "gaussian_frustum", "positional_channels", "image_tensor",
           "NEAR_LIFT", "NEAR_RENDER", "FRUSTUM_MARGIN", "NUM_POSITIONAL"]

NEAR_LIFT = 0.1         # m: voxels closer than this to a camera plane are not lifted from it
NEAR_RENDER = 1.0       # m: anchors closer than this to a camera spawn no Gaussian for it
FRUSTUM_MARGIN = 0.1    # fraction of the image size added on each side for the frustum test
NUM_POSITIONAL = 5      # x, y, z, range (normalised) and the fraction of cameras that see it


def voxel_centres(grid: GridConfig) -> np.ndarray:
    """(X, Y, Z, 3) float64 ego-frame centres ``min + (i + 0.5) * size``."""
    axes = [lo + (np.arange(n) + 0.5) * grid.voxel_size
            for lo, n in zip(grid.range_min, grid.shape)]
    gx, gy, gz = np.meshgrid(*axes, indexing="ij")
    return np.stack([gx, gy, gz], axis=-1)


def _check_rig(cam_to_ego, K):
    dims = check_array("cam_to_ego", cam_to_ego, ("V", 4, 4))
    check_array("K", K, ("V", 3, 3), dims)
    return dims["V"]


def viewmats_from_cam_to_ego(cam_to_ego: np.ndarray) -> np.ndarray:
    """(V, 4, 4) world (= ego) -> camera matrices: the inverse rigid transforms."""
    check_array("cam_to_ego", cam_to_ego, ("V", 4, 4))
    R = cam_to_ego[:, :3, :3]
    t = cam_to_ego[:, :3, 3]
    out = np.zeros_like(cam_to_ego, dtype=np.float64)
    Rt = np.swapaxes(R, 1, 2)
    out[:, :3, :3] = Rt
    out[:, :3, 3] = -np.einsum("vij,vj->vi", Rt, t)
    out[:, 3, 3] = 1.0
    return out


def camera_centres(cam_to_ego: np.ndarray) -> np.ndarray:
    """(V, 3) camera centres in the ego frame (the translation of cam_to_ego)."""
    check_array("cam_to_ego", cam_to_ego, ("V", 4, 4))
    return np.asarray(cam_to_ego[:, :3, 3], dtype=np.float64)


def project_points(points: np.ndarray, cam_to_ego: np.ndarray, K: np.ndarray):
    """Project ego points into every camera.

    points (N, 3) -> (uv (V, N, 2) image pixels, z (V, N) camera depth). Points
    with z <= 1e-9 get uv = (-1e9, -1e9), far outside any image.
    """
    V = _check_rig(cam_to_ego, K)
    check_array("points", points, ("N", 3))
    E = viewmats_from_cam_to_ego(cam_to_ego)
    # p_cam = R p + t for every camera; a batched matmul, 17x faster than the same einsum
    # for the 24 neighbour cameras x 80k voxels of a multi-frame step (docs/performance.md)
    pc = points @ E[:, :3, :3].transpose(0, 2, 1) + E[:, None, :3, 3]
    z = pc[..., 2]
    ok = z > 1e-9
    zs = np.where(ok, z, 1.0)
    u = K[:, None, 0, 0] * pc[..., 0] / zs + K[:, None, 0, 2]
    v = K[:, None, 1, 1] * pc[..., 1] / zs + K[:, None, 1, 2]
    uv = np.stack([np.where(ok, u, -1e9), np.where(ok, v, -1e9)], axis=-1)
    assert uv.shape == (V, points.shape[0], 2)
    return uv, z


def backproject_pixels(cams, rows, cols, depth, K: np.ndarray, cam_to_ego: np.ndarray):
    """The inverse of :func:`project_points` for single pixels: (N,) camera index, pixel
    row and column, camera depth z -> (N, 3) ego points (float64).

        p_cam = z [(j + 0.5 - cx) / fx, (i + 0.5 - cy) / fy, 1],   p_ego = cam_to_ego p_cam
    """
    K = np.asarray(K, np.float64)
    cam_to_ego = np.asarray(cam_to_ego, np.float64)
    z = np.asarray(depth, np.float64)
    fx, fy = K[cams, 0, 0], K[cams, 1, 1]
    cx, cy = K[cams, 0, 2], K[cams, 1, 2]
    pc = np.stack([(cols + 0.5 - cx) / fx * z, (rows + 0.5 - cy) / fy * z, z], axis=1)
    return np.einsum("nij,nj->ni", cam_to_ego[cams, :3, :3], pc) + cam_to_ego[cams, :3, 3]


def lifting_coords(points: np.ndarray, cam_to_ego: np.ndarray, K: np.ndarray, stride: int,
                   near: float = NEAR_LIFT):
    """Feature-map coordinates of every point in every camera, for the lifting.

    Returns (coords (V, N, 2) in feature-map pixels = image pixels / stride,
    in_front (V, N) bool: z > near, z (V, N) camera depth). Whether the point
    also falls inside the feature map is decided by the bilinear sampler's
    validity rule.
    """
    if not isinstance(stride, (int, np.integer)) or stride < 1:
        raise ValueError(f"stride: expected a positive int, got {stride!r}")
    uv, z = project_points(points, cam_to_ego, K)
    return uv / float(stride), z > near, z


def gaussian_frustum(points: np.ndarray, cam_to_ego: np.ndarray, K: np.ndarray, image_hw,
                     near: float = NEAR_RENDER, margin: float = FRUSTUM_MARGIN) -> np.ndarray:
    """(V, N) bool: the anchors that spawn a Gaussian for each camera (see module docstring)."""
    H, W = (int(s) for s in image_hw)
    uv, z = project_points(points, cam_to_ego, K)
    mu, mv = margin * W, margin * H
    return ((z > near) & (uv[..., 0] > -mu) & (uv[..., 0] < W + mu)
            & (uv[..., 1] > -mv) & (uv[..., 1] < H + mv))


def positional_channels(grid: GridConfig, seen_fraction: np.ndarray) -> np.ndarray:
    """(NUM_POSITIONAL, X, Y, Z) constant input channels of the voxel head.

    x / max|x|, y / max|y|, z scaled to [-1, 1], the horizontal range
    sqrt(x^2 + y^2) / max|x|, and ``seen_fraction`` (X, Y, Z): the fraction of
    cameras whose features were averaged into the voxel (0 = seen by none).
    Lifted features are constant along each camera ray; these channels let the
    3D head tell the voxels of one ray apart (where along the ray it is).
    """
    check_shape("seen_fraction", seen_fraction, tuple(grid.shape))
    c = voxel_centres(grid)
    lo, hi = np.asarray(grid.range_min, float), np.asarray(grid.range_max, float)
    half = np.maximum(np.abs(lo), np.abs(hi))
    x = c[..., 0] / half[0]
    y = c[..., 1] / half[1]
    z = 2.0 * (c[..., 2] - lo[2]) / (hi[2] - lo[2]) - 1.0
    r = np.hypot(c[..., 0], c[..., 1]) / half[0]
    return np.stack([x, y, z, r, seen_fraction.astype(np.float64)], axis=0)


def image_tensor(images: np.ndarray, dtype=np.float32) -> np.ndarray:
    """(V, H, W, 3) uint8 RGB -> (V, 5, H, W) network input.

    Channels 0-2: (rgb / 255 - 0.5) / 0.25. Channels 3-4: the pixel-centre
    coordinates u / W and v / H mapped to [-1, 1] ("CoordConv"). The row of a
    pixel is a strong depth cue for the ground with a fixed rig; a plain
    convolution cannot see it away from the image border.
    """
    check_shape("images", images, ("V", "H", "W", 3))
    if images.dtype != np.uint8:
        raise TypeError(f"images: expected uint8 RGB, got dtype {images.dtype}")
    V, H, W, _ = images.shape
    rgb = (images.astype(dtype) / 255.0 - 0.5) / 0.25
    out = np.empty((V, 5, H, W), dtype)
    out[:, :3] = rgb.transpose(0, 3, 1, 2)
    out[:, 3] = (2.0 * (np.arange(W) + 0.5) / W - 1.0)[None, None, :]
    out[:, 4] = (2.0 * (np.arange(H) + 0.5) / H - 1.0)[None, :, None]
    return out
