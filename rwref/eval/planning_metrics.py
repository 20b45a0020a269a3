"""Planning metrics: L2 error and collision rate (Table 3), in both conventions.

Trajectories are future ego waypoints in the *current* ego frame (x forward,
y left), shape (S, T, 2) for S samples and T future steps at 2 Hz, so steps
2, 4, 6 are 1 s, 2 s, 3 s.

L2 (per sample, step t):   e_t = || p^_t - p_t ||_2
  * single-step (what OccWorld / RenderWorld tables quote):  L2@t = mean_samples e_t
  * ST-P3 average over the waypoints up to t:                L2avg@t = mean_samples mean_{k<=t} e_k

Collision (per sample, step t): the ego box (length 4.084 m along the heading,
width 1.85 m, centre 0.5 m ahead of the waypoint) is placed at the planned
waypoint with the heading of the planned segment; it collides when it covers a
BEV cell occupied by an agent box at that step. BEV: 200 x 200 cells of 0.5 m
centred on the ego. As in ST-P3, a step counts only when the ground-truth
trajectory's box does *not* collide there (so annotation overlaps with the
expert's own path are not charged to the planner).
  * single-step rate at t:   fraction of samples colliding at step t
  * averaged rate at t:      mean over steps k <= t of the single-step rates
"""

from __future__ import annotations

import numpy as np

__all__ = ["EGO_LENGTH", "EGO_WIDTH", "EGO_FORWARD_SHIFT", "BEV_CELLS", "BEV_RES",
           "l2_errors", "l2_metrics", "rasterize_boxes", "ego_box_cells", "collisions",
           "collision_metrics", "headings_from_waypoints"]

EGO_LENGTH, EGO_WIDTH, EGO_FORWARD_SHIFT = 4.084, 1.85, 0.5
BEV_CELLS, BEV_RES = 200, 0.5


def _check_traj(name, traj):
    if not isinstance(traj, np.ndarray) or traj.ndim != 3 or traj.shape[-1] != 2:
        raise ValueError(f"{name}: expected (S, T, 2) waypoints, got "
                         f"{getattr(traj, 'shape', type(traj).__name__)}")
    if not np.isfinite(traj).all():
        raise ValueError(f"{name}: non-finite waypoint at {tuple(np.argwhere(~np.isfinite(traj))[0])}")


def l2_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(S, T) Euclidean errors of each waypoint."""
    _check_traj("pred", pred)
    _check_traj("gt", gt)
    if pred.shape != gt.shape:
        raise ValueError(f"pred shape {pred.shape} != gt shape {gt.shape}")
    return np.linalg.norm(pred - gt, axis=-1)


def l2_metrics(pred: np.ndarray, gt: np.ndarray, steps=(2, 4, 6)) -> dict:
    """{'single': {t: L2}, 'stp3': {t: L2avg}} for 1-based step numbers ``steps``."""
    e = l2_errors(pred, gt)
    out = {"single": {}, "stp3": {}}
    for t in steps:
        if t > e.shape[1]:
            raise ValueError(f"step {t} beyond the {e.shape[1]} future steps")
        out["single"][t] = float(e[:, t - 1].mean())
        out["stp3"][t] = float(e[:, :t].mean())
    return out


def _cell_centres():
    c = (np.arange(BEV_CELLS) + 0.5) * BEV_RES - BEV_CELLS * BEV_RES / 2
    return np.meshgrid(c, c, indexing="ij")  # [x index, y index]


_CX, _CY = _cell_centres()


def _inside_box(cx, cy, length, width, yaw, px=_CX, py=_CY):
    dx, dy = px - cx, py - cy
    c, s = np.cos(yaw), np.sin(yaw)
    along = dx * c + dy * s
    across = -dx * s + dy * c
    return (np.abs(along) <= length / 2) & (np.abs(across) <= width / 2)


def rasterize_boxes(boxes: np.ndarray) -> np.ndarray:
    """(200, 200) bool BEV occupancy of boxes (M, 5) = [cx, cy, width, length, yaw]
    in the ego frame (nuScenes size order: width across, length along the heading).

    A cell is inside a box when its centre is (``_inside_box``). Only the cells
    within the box's half-diagonal of its centre can be, so each box tests just
    that square window of the grid (a few dozen cells instead of 40 000); the
    result is the same as testing every cell (``tests/eval/test_planning_metrics.py``).
    """
    grid = np.zeros((BEV_CELLS, BEV_CELLS), bool)
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 5)
    half_extent = BEV_CELLS * BEV_RES / 2
    for cx, cy, w, l, yaw in boxes:
        reach = 0.5 * np.hypot(l, w) + BEV_RES            # one cell of margin
        # cell i has its centre at (i + 0.5) * BEV_RES - half_extent
        lo = np.floor((np.array([cx, cy]) - reach + half_extent) / BEV_RES - 0.5).astype(int)
        hi = np.ceil((np.array([cx, cy]) + reach + half_extent) / BEV_RES - 0.5).astype(int) + 1
        lo, hi = np.clip(lo, 0, BEV_CELLS), np.clip(hi, 0, BEV_CELLS)
        if (hi <= lo).any():
            continue                                      # entirely off the grid
        win = (slice(lo[0], hi[0]), slice(lo[1], hi[1]))
        grid[win] |= _inside_box(cx, cy, l, w, yaw, _CX[win], _CY[win])
    return grid


def headings_from_waypoints(traj: np.ndarray) -> np.ndarray:
    """(S, T) heading of each step: direction from the previous waypoint (the origin
    for step 1); a segment shorter than 1 cm keeps the previous heading (0 at start)."""
    prev = np.concatenate([np.zeros_like(traj[:, :1]), traj[:, :-1]], axis=1)
    seg = traj - prev
    yaw = np.arctan2(seg[..., 1], seg[..., 0])
    short = np.linalg.norm(seg, axis=-1) < 1e-2
    for t in range(traj.shape[1]):
        yaw[:, t] = np.where(short[:, t], yaw[:, t - 1] if t else 0.0, yaw[:, t])
    return yaw


def ego_box_cells(x: float, y: float, yaw: float) -> np.ndarray:
    """(200, 200) bool cells covered by the ego box at waypoint (x, y) with heading yaw."""
    cx = x + EGO_FORWARD_SHIFT * np.cos(yaw)
    cy = y + EGO_FORWARD_SHIFT * np.sin(yaw)
    return _inside_box(cx, cy, EGO_LENGTH, EGO_WIDTH, yaw)


def collisions(pred: np.ndarray, gt: np.ndarray, agent_boxes) -> np.ndarray:
    """(S, T) bool: planned box hits an agent cell where the GT box does not.

    agent_boxes[s][t] is an (M, 5) array of [cx, cy, w, l, yaw] in sample s's
    current ego frame at future step t.
    """
    _check_traj("pred", pred)
    _check_traj("gt", gt)
    S, T, _ = pred.shape
    if len(agent_boxes) != S or any(len(a) != T for a in agent_boxes):
        raise ValueError(f"agent_boxes must be a list of S={S} lists of T={T} box arrays")
    yaw_p, yaw_g = headings_from_waypoints(pred), headings_from_waypoints(gt)
    out = np.zeros((S, T), bool)
    for s in range(S):
        for t in range(T):
            occ = rasterize_boxes(agent_boxes[s][t])
            if not occ.any():
                continue
            hit_pred = (ego_box_cells(*pred[s, t], yaw_p[s, t]) & occ).any()
            hit_gt = (ego_box_cells(*gt[s, t], yaw_g[s, t]) & occ).any()
            out[s, t] = hit_pred and not hit_gt
    return out


def collision_metrics(pred, gt, agent_boxes, steps=(2, 4, 6)) -> dict:
    """{'single': {t: rate}, 'stp3': {t: averaged rate}} as fractions (x100 for %)."""
    hits = collisions(pred, gt, agent_boxes)
    rate = hits.mean(axis=0)
    return {"single": {t: float(rate[t - 1]) for t in steps},
            "stp3": {t: float(rate[:t].mean()) for t in steps}}
