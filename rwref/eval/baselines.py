"""The two baselines of the paper's tables.

* **Copy&Paste** (Table 2): every future frame is the last observed occupancy,
  o^_{T+k} = o_T.
* **Constant velocity** (Table 3): the last observed displacement, expressed in
  the current ego frame, is repeated: p^_k = k * (p_T - p_{T-1}), k = 1..T_f.
  (No yaw rate: a turning car is extrapolated along its current tangent.)
"""

from __future__ import annotations

import numpy as np

__all__ = ["copy_paste", "constant_velocity"]


def copy_paste(last_occupancy: np.ndarray, steps: int) -> np.ndarray:
    """(steps, X, Y, Z) copies of the last observed (X, Y, Z) class grid."""
    if last_occupancy.ndim != 3:
        raise ValueError(f"last_occupancy: expected (X, Y, Z), got {last_occupancy.shape}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    return np.repeat(last_occupancy[None], steps, axis=0)


def constant_velocity(last_displacement: np.ndarray, steps: int) -> np.ndarray:
    """(S, steps, 2) waypoints from (S, 2) last displacements (current ego frame)."""
    d = np.asarray(last_displacement, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 2:
        raise ValueError(f"last_displacement: expected (S, 2), got {d.shape}")
    k = np.arange(1, steps + 1, dtype=np.float64)
    return d[:, None, :] * k[None, :, None]
