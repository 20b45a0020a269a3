"""Entry checks for a set of Gaussians, used by ``render()``.

A NaN in one Gaussian's mean would otherwise spread silently through the
sort, the compositing and every gradient. So before splatting we check the
shapes and the values, and name the first bad entry.

Shapes: means (N, 3), quats (N, 4) (w, x, y, z), scales (N, 3),
opacities (N,) in [0, 1], colors (N, C) (semantic or RGB channels).
"""

from __future__ import annotations

from ..core.checks import check_array, check_in_range

__all__ = ["validate_gaussians"]


def validate_gaussians(means, quats, scales, opacities=None, colors=None) -> int:
    """Check shapes, float dtypes and values; return N.

    Raises ``ValueError`` naming the array and the first bad index for a wrong
    shape, a non-finite value, or an opacity outside [0, 1]; ``TypeError`` for
    a non-array or a non-float dtype. A zero quaternion is allowed (it gives
    the identity rotation, see ``rwref.splat.covariance``).
    """
    dims = check_array("means", means, ("N", 3))
    check_array("quats", quats, ("N", 4), dims)
    check_array("scales", scales, ("N", 3), dims)
    if opacities is not None:
        check_array("opacities", opacities, ("N",), dims)
        check_in_range("opacities", opacities, 0.0, 1.0)
    if colors is not None:
        check_array("colors", colors, ("N", "C"), dims)
    return int(dims["N"])
