"""From per-step ego displacements to planned waypoints in the current ego frame.

d_ego predicts, for each future step k, the displacement d_k from frame c+k-1 to c+k
*in the ego frame of c+k-1* (the convention of ``rwref.data.sequences``). The planning
metrics want the waypoints W_k in the frame of the current frame c:

    W_k = sum_{j=1..k} R(psi_{j-1}) d_j,     psi_0 = 0,  psi_j = psi_{j-1} + dpsi_j

The model does not predict the heading change dpsi_j, so we take it from the
displacement itself under a constant-curvature (circular-arc) step: the chord of an
arc that turns by dpsi points at dpsi / 2 from the starting heading, forwards or
backwards, hence

    dpsi_j = 2 arctan(d_{j,y} / d_{j,x})        (0 when |d_{j,x}| < 1 cm: standing still)

which is exact for motion on a circle at constant speed (a test checks it).
``heading="none"`` ignores rotation (W_k = sum d_j), the cruder reading.

The constant-velocity baseline needs the last observed displacement in the *current*
frame: rotate d_c (given in frame c-1) by the observed heading change psi_c into c,
d' = R(-psi_c) d_c.

Shapes: steps (S, F, 2) -> waypoints (S, F, 2); yaw (S,).
"""

from __future__ import annotations

import numpy as np

__all__ = ["arc_heading_change", "waypoints_from_steps", "rotate_into_next_frame"]

_STILL = 1e-2   # metres: below this forward motion the heading is kept


def _check_steps(name, a):
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 3 or a.shape[-1] != 2:
        raise ValueError(f"{name}: expected (S, F, 2) displacements, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError(f"{name}: non-finite displacement at {tuple(np.argwhere(~np.isfinite(a))[0])}")
    return a


def arc_heading_change(steps) -> np.ndarray:
    """(S, F, 2) -> (S, F) heading change of each step, 2 arctan(dy / dx) (0 when standing)."""
    d = _check_steps("steps", steps)
    dx, dy = d[..., 0], d[..., 1]
    moving = np.abs(dx) >= _STILL
    safe = np.where(moving, dx, 1.0)
    return np.where(moving, 2.0 * np.arctan(dy / safe), 0.0)


def waypoints_from_steps(steps, heading: str = "arc") -> np.ndarray:
    """(S, F, 2) step displacements (each in the previous frame) -> (S, F, 2) waypoints."""
    d = _check_steps("steps", steps)
    if heading not in ("arc", "none"):
        raise ValueError(f"heading must be 'arc' or 'none', got {heading!r}")
    if heading == "none":
        return np.cumsum(d, axis=1)
    dpsi = arc_heading_change(d)
    psi = np.concatenate([np.zeros_like(dpsi[:, :1]), np.cumsum(dpsi, axis=1)[:, :-1]], axis=1)
    c, s = np.cos(psi), np.sin(psi)
    rotated = np.stack([c * d[..., 0] - s * d[..., 1], s * d[..., 0] + c * d[..., 1]], axis=-1)
    return np.cumsum(rotated, axis=1)


def rotate_into_next_frame(disp, yaw) -> np.ndarray:
    """(S, 2) displacements in frame c-1, (S,) heading change into c -> (S, 2) in frame c."""
    d = np.asarray(disp, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 2 or yaw.shape != (d.shape[0],):
        raise ValueError(f"disp (S, 2) and yaw (S,) expected, got {d.shape} and {yaw.shape}")
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=-1)
