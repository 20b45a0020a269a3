"""Reference case for Eq. 4-5: "rasterization" (tile binning + alpha compositing).

Ten Gaussians given directly in 2D (means2d, conics, opacities, colors,
depths, radii) on a 20 x 18 image, C = 3, float64, composited by the NumPy
reference (:mod:`rwref.splat.composite`). The scene takes every branch
of the compositor and keeps a margin from each of its discontinuities, so a
cross-checker's rounding cannot flip a decision:

* five ordinary Gaussians, some straddling the tile border (x = 16, y = 16)
  and the image edge; far from their means most pairs are skipped
  (alpha < 1/255);
* a stack of four wide, nearly opaque Gaussians in the middle: pixels there
  stop early (T (1 - alpha) <= 1e-4, the stopping Gaussian is not added);
* one Gaussian with o = 0.9995 sitting 0.02 px from the centre of pixel
  (x=5, y=4), where alpha is clamped to 0.999 (zero gradient there).

Intermediates: the tile bins (tile_offsets, flatten_ids: gsplat's
isect_offsets / flatten_ids in CSR form, see ``rwref.splat.tiles``), and per
pixel the final transmittance T_final, the last-contributor count
``last_count`` (tile-list position + 1 of the last added Gaussian, 0 = none)
and ``n_visited`` (tile-list entries evaluated). Integer arrays are stored as
float64. Note: Gaussians with opacity < 1/255 are not binned (they can never
pass the alpha test); none of this case's Gaussians is that faint.
"""

from __future__ import annotations

import numpy as np

from ..splat.composite import composite_backward, composite_forward

from .registry import case_arrays, register

__all__ = ["RASTER_WIDTH", "RASTER_HEIGHT", "raster_scene"]

RASTER_WIDTH, RASTER_HEIGHT = 20, 18


def _covariances(rng, n, std_lo, std_hi):
    std = rng.uniform(std_lo, std_hi, (n, 2))
    theta = rng.uniform(0, np.pi, n)
    c, s = np.cos(theta), np.sin(theta)
    R = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], 1)
    return R @ (std[:, :, None] ** 2 * np.eye(2)) @ np.swapaxes(R, 1, 2)


def raster_scene(rng: np.random.Generator, n: int = 10, width: int = RASTER_WIDTH,
                 height: int = RASTER_HEIGHT) -> dict:
    """The case's composite_forward keyword arguments (see the module docstring)."""
    k = n - 5
    means = np.concatenate([
        np.stack([rng.uniform(-3, width + 3, k), rng.uniform(-3, height + 3, k)], 1),
        rng.uniform([8, 7], [12, 11], (4, 2)),          # the opaque stack
        [[5 + 0.5 + 0.02, 4 + 0.5]]])                   # the clamped one
    cov = np.concatenate([_covariances(rng, k, 1.0, 4.0), _covariances(rng, 4, 4.0, 6.0),
                          _covariances(rng, 1, 1.0, 1.5)])
    opacities = np.concatenate([rng.uniform(0.2, 0.9, k), rng.uniform(0.93, 0.97, 4), [0.9995]])
    inv = np.linalg.inv(cov)
    conics = np.stack([inv[:, 0, 0], inv[:, 0, 1], inv[:, 1, 1]], axis=1)
    radii = np.ceil(3.33 * np.sqrt(np.stack([cov[:, 0, 0], cov[:, 1, 1]], 1))).astype(np.int32)
    return dict(means2d=means, conics=conics, opacities=opacities,
                colors=rng.uniform(-1, 1, (n, 3)), depths=rng.uniform(1.0, 20.0, n),
                radii=radii, width=width, height=height, background=rng.uniform(0, 1, 3))


@register("rasterization", eqs=[4, 5], seed=401)
def rasterization_case(rng):
    """Tile binning and alpha compositing (Eq. 4-5) of 10 Gaussians on a 20 x 18 image."""
    scene = raster_scene(rng)
    out, cache = composite_forward(**scene)
    dimage = rng.standard_normal(out.image.shape)
    ddepth = rng.standard_normal(out.depth.shape)
    dalpha = rng.standard_normal(out.alpha.shape)
    g = composite_backward(dimage, ddepth, dalpha, cache)
    f64 = lambda a: np.asarray(a, dtype=np.float64)   # noqa: E731
    return case_arrays(
        inputs={"means2d": scene["means2d"], "conics": scene["conics"],
                "opacities": scene["opacities"], "colors": scene["colors"],
                "depths": scene["depths"], "radii": f64(scene["radii"]),
                "background": scene["background"], "width": f64(scene["width"]),
                "height": f64(scene["height"])},
        cotangents={"image": dimage, "depth": ddepth, "alpha": dalpha},
        intermediates=[("tile_offsets", f64(cache.bins.tile_offsets)),
                       ("flatten_ids", f64(cache.bins.flatten_ids)),
                       ("T_final", cache.T_final),
                       ("last_count", f64(cache.last_count)),
                       ("n_visited", f64(cache.n_visited))],
        outputs={"image": out.image, "depth": out.depth, "alpha": out.alpha},
        grad_inputs={"means2d": g.dmeans2d, "conics": g.dconics, "opacities": g.dopacities,
                     "colors": g.dcolors, "depths": g.ddepths})
