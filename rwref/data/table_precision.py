"""The precision of the floats in our nuScenes tables and annotations.json: 8 digits.

Why round at all
----------------
Two CPUs that compute a value a few ulp apart (``rwref/data/pmath.py`` removes most
such differences from the generator, but not from code we do not control) would write
different digits, and the data set's bytes would differ. Rounded to 8 significant
digits, a value changes only if it lies within those few ulp of a rounding midpoint.
The midpoints are at least 1e-8 of the value apart and a CPU difference of k ulp is at
most k * 2.2e-16 of it, so a written value flips with a chance of at most
2 k 2.2e-16 / 1e-8 ~ 4.4e-8 k. The tiny tables hold 7.8e5 floats: even if every one of
them differed by an ulp, a flip would happen in about one generation in 30. The portable
check (``rwref.data.portable``) tolerates it anyway (rows are compared at 6 digits).

Why 8 digits is enough
----------------------
8 digits keep 5 um at 100-999 m (the town's extent), 5e-9 in a quaternion component
(1e-8 rad), 1e-6 px in an intrinsic: far below anything the data are used for (the
LiDAR points themselves are float32: 4 um at 35 m). Values below 1e-12 in magnitude
(the rounding noise of exact zeros, such as the x and y of a level camera's quaternion)
are written as 0.

The geometry is the written geometry
------------------------------------
The generator renders, scans and voxelises with exactly the poses and intrinsics the
tables will hold (:func:`as_written_pose`, :func:`as_written_matrix`), so a reader that
rebuilds a camera or the LiDAR from the tables gets the generator's matrices to the
last bit, not a 1e-8 approximation of them.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = ["TABLE_SIGNIFICANT_DIGITS", "round_significant", "table_float", "table_floats",
           "table_quat", "as_written_pose", "as_written_matrix"]

TABLE_SIGNIFICANT_DIGITS = 8
_ZERO = 1e-12


def round_significant(v: float, digits: int) -> float:
    """``v`` rounded to ``digits`` significant digits; |v| < 1e-12 -> 0.0.

    Python's formatting rounds correctly (half-even on the exact binary value), the same
    on every machine.
    """
    if abs(v) < _ZERO:
        return 0.0
    return float(f"{v:.{digits}g}")


def table_float(v) -> float:
    """``v`` as a table holds it (TABLE_SIGNIFICANT_DIGITS digits). NaN or inf is an error:
    the tables hold poses, sizes and intrinsics."""
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"table value must be finite, got {v}")
    return round_significant(v, TABLE_SIGNIFICANT_DIGITS)


def table_floats(values) -> list:
    return [table_float(v) for v in values]


def table_quat(q) -> list:
    """A (w, x, y, z) quaternion as a table holds it, with one sign for each rotation.

    q and -q are the same rotation. After rounding, w > 0, or w == 0 and the first
    non-zero component > 0: a heading of +pi and one of -pi (cos(pi/2) ~ +-6e-17, which
    rounds to 0) give the same row.
    """
    q = table_floats(q)
    lead = next((v for v in q if v != 0.0), 0.0)
    return [-v + 0.0 for v in q] if lead < 0 else q


def _grid_neighbours(v: float) -> list:
    """v and its two neighbours on the TABLE_SIGNIFICANT_DIGITS grid (0 stays 0)."""
    if v == 0.0:
        return [0.0]
    unit = 10.0 ** (math.floor(math.log10(abs(v))) - TABLE_SIGNIFICANT_DIGITS + 1)
    return [v] + [table_float(v + d * unit) for d in (-1.0, 1.0)]


def as_written_pose(T) -> np.ndarray:
    """The 4x4 a reader rebuilds from the table row of the rigid transform ``T``.

    T -> (quaternion q, translation t) -> rounded row (table_quat, table_float) -> 4x4 A.
    The reader normalises the rounded quaternion, and the normalised one can round to a
    neighbouring 8-digit row, so writing A would not give A's row back. We therefore take
    the row that is its own round trip (row -> A -> table_quat(quaternion of A) == row):
    the rounded q itself almost always, else the nearest such row among the 3^4 rows one
    grid step around it. Then ``as_written_pose(A)`` is A itself (tested).
    """
    from .transforms import transform_from_quat, transform_to_quat
    q, t = transform_to_quat(T)
    row_t = table_floats(t)
    first = table_quat(q)
    A = transform_from_quat(first, row_t)
    if table_quat(transform_to_quat(A)[0]) == first:
        return A
    around = sorted((list(c) for c in itertools.product(*(_grid_neighbours(v) for v in first))),
                    key=lambda c: float(np.sum((np.asarray(c) / np.linalg.norm(c) - q) ** 2)))
    for row_q in around:
        A = transform_from_quat(row_q, row_t)
        if table_quat(transform_to_quat(A)[0]) == row_q:
            return A
    raise RuntimeError(f"as_written_pose: no 8-digit rotation row of {np.asarray(T).tolist()} "
                       f"survives its own round trip")


def as_written_matrix(K) -> np.ndarray:
    """A matrix (an intrinsic K) with every entry as a table holds it."""
    K = np.asarray(K, dtype=np.float64)
    return np.array([table_floats(row) for row in K])
