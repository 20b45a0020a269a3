"""The two implementations render() can run, as one ``Backend`` each: NUMPY and NUMBA.

A Backend is the set of per-camera functions render() and render_backward() call, so
the renderer is written once and reads the same for both:

    idx          = camera_candidates(means, scales, viewmat, K, width, height, near, far)
    rows         = take_rows(a, idx)                           a[idx]
    proj, pcache = project_forward(means, quats, scales, viewmat, K, width, height,
                                   near, far)                  Eq. 2-3
    ccache       = composite_into(out, means2d, conics, opacities, colors, depths,
                                  radii, width, height, background)   Eq. 4-5 into out
    grads        = composite_backward(dimage, ddepth, dalpha, ccache)
    pgrads       = project_backward(ProjectedCotangents, pcache)
    add_rows(dst, idx, src)                                    dst[idx] += src

NUMPY is the reference a reader studies (``projection.py``, ``composite.py`` and plain
indexing); NUMBA the parallel twins of ``fast/`` with the same contract. The NumPy
entries check every camera's inputs; the Numba ones skip the value checks of what
render() has checked once for the whole scene (means, quats, scales, opacities,
colors) and write the images straight into render()'s arrays.

:func:`resolve_backend` is the one place a ``backend=`` value becomes a Backend: a
Backend, or a name that ``rwref.core.backend.backend_name`` resolves ("numpy",
"numba", or "auto": Numba unless the JIT is disabled).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

from ..core.backend import backend_name
from . import composite, projection
from .fast import camera_scatter, composite_numba, projection_numba

__all__ = ["Backend", "NUMPY", "NUMBA", "BACKENDS", "resolve_backend"]


class Backend(NamedTuple):
    """The per-camera functions of the renderer (signatures in the module docstring)."""
    name: str                      # "numpy" | "numba"
    camera_candidates: Callable    # render()'s pre-cull: indices of a superset of the kept
    take_rows: Callable            # a[idx] along axis 0
    project_forward: Callable      # Eq. 2-3 of one camera
    project_backward: Callable
    composite_into: Callable       # Eq. 4-5 of one camera, written into a CompositeOutputs
    composite_backward: Callable
    add_rows: Callable             # dst[idx] += src, idx strictly increasing


def _take_rows(a, idx):
    return np.take(a, idx, axis=0)     # a[idx], faster for these narrow rows


def _add_rows(dst, idx, src) -> None:
    dst[idx] += src                    # idx has no repeats: each row is added once


def _project_reference(means, quats, scales, viewmat, K, width, height, near, far):
    return projection.project_forward(means, quats, scales, viewmat, K, width, height,
                                      near=near, far=far)


def _composite_reference(out, means2d, conics, opacities, colors, depths, radii, width,
                         height, background):
    images, cache = composite.composite_forward(means2d, conics, opacities, colors, depths,
                                                radii, width, height, background)
    out.image[...], out.depth[...], out.alpha[...] = images
    return cache


def _project_numba(means, quats, scales, viewmat, K, width, height, near, far):
    # render() has checked the scene's values once, not again per camera
    return projection_numba.project_forward_numba(means, quats, scales, viewmat, K, width,
                                                  height, near=near, far=far,
                                                  check_finite=False)


def _composite_numba(out, means2d, conics, opacities, colors, depths, radii, width, height,
                     background):
    # Into render()'s arrays without a copy; opacities and colors were checked by render()
    return composite_numba.composite_forward(means2d, conics, opacities, colors, depths,
                                             radii, width, height, background, out=out,
                                             check_attributes=False)[1]


NUMPY = Backend("numpy", projection.camera_candidates, _take_rows, _project_reference,
                projection.project_backward, _composite_reference,
                composite.composite_backward, _add_rows)
NUMBA = Backend("numba", projection_numba.camera_candidates_numba,
                camera_scatter.take_rows_numba, _project_numba,
                projection_numba.project_backward_numba, _composite_numba,
                composite_numba.composite_backward, camera_scatter.add_rows_numba)
BACKENDS = {b.name: b for b in (NUMPY, NUMBA)}


def resolve_backend(backend) -> Backend:
    """The Backend for a ``backend=`` value: a Backend itself, or "numpy", "numba" or
    "auto" (``rwref.core.backend.backend_name``). ValueError for anything else."""
    if isinstance(backend, Backend):
        return backend
    return BACKENDS[backend_name(backend)]
