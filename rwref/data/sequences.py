"""Windows of keyframes for the world model (DESIGN.md §6; Eq. 17, 20 targets).

A window around the "current" keyframe c holds ``history`` frames c-H+1 .. c (the
current one included; 5 frames = 2 s at 2 Hz) and ``future`` frames c+1 .. c+F
(6 frames = 3 s), T = H + F frames in all, all from one scene.

Ego motion, always in the ego frame (x forward, y left) at the LIDAR_TOP keyframes,
with E_t the 4x4 ego->global pose of frame t:

* step displacement of frame t: the (x, y) of inv(E_{t-1}) E_t, i.e. where the ego went
  between t-1 and t, seen from t-1. Driving straight at 5 m/s at 2 Hz gives (2.5, 0);
  a left turn gives y > 0. ``step_displacement[t]`` of a window is this for each frame;
  frame 0 of a window uses the frame before the window when the scene has one
  (``step_valid[0]`` False otherwise, with zeros). It is both the ego token's
  "previous displacement" input at frame t and the target of the d_ego head at t-1.
* future waypoints: (x, y) of inv(E_c) E_{c+k}, k = 1..F: the cumulative path relative
  to the current frame, which the planning L2 metric compares.

Agent boxes for collision checks: per future step k, every annotated box at frame c+k
moved into the current ego frame: (x, y, z, w, l, h, yaw) with yaw relative to the
current heading, padded to the largest count with ``agent_mask``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Preset
from ..core.checks import check_shape
from .classes import OCC3D_CLASSES, RAW_TO_MERGED_NAME
from .dataset import TinyDataset
from . import pmath
from .transforms import compose, invert_transform, quat_to_rotmat

__all__ = ["step_displacements", "relative_waypoints", "relative_yaws", "window_centres",
           "SequenceWindow", "SceneSequences", "boxes_in_frame"]


def _check_poses(name, poses):
    poses = np.asarray(poses, dtype=np.float64)
    check_shape(name, poses, (None, 4, 4))
    return poses


def step_displacements(ego_to_global) -> np.ndarray:
    """(T, 4, 4) poses -> (T-1, 2): row t-1 is the (x, y) of inv(E_{t-1}) E_t."""
    E = _check_poses("ego_to_global", ego_to_global)
    return np.stack([compose(invert_transform(a), b)[:2, 3] for a, b in zip(E[:-1], E[1:])]) \
        if len(E) > 1 else np.zeros((0, 2))


def relative_yaws(ego_to_global) -> np.ndarray:
    """(T, 4, 4) -> (T-1,): heading change from frame t-1 to t (rad, left turn > 0)."""
    E = _check_poses("ego_to_global", ego_to_global)
    out = []
    for a, b in zip(E[:-1], E[1:]):
        R = compose(invert_transform(a), b)[:3, :3]
        out.append(pmath.arctan2(R[1, 0], R[0, 0]))
    return np.asarray(out, dtype=np.float64)


def relative_waypoints(ego_to_global, ref: int) -> np.ndarray:
    """(T, 4, 4) -> (T, 2): (x, y) of every frame in the ego frame of frame ``ref``."""
    E = _check_poses("ego_to_global", ego_to_global)
    inv = invert_transform(E[ref])
    return np.stack([compose(inv, e)[:2, 3] for e in E])


def window_centres(num_frames: int, history: int, future: int, scene: str = "?") -> range:
    """Valid current-frame indices c: history-1 <= c <= num_frames - future - 1."""
    if history < 1 or future < 0:
        raise ValueError(f"history must be >= 1 and future >= 0, got {history}, {future}")
    if num_frames < history + future:
        raise ValueError(f"scene {scene!r} has {num_frames} keyframes, fewer than history + future "
                         f"= {history} + {future} = {history + future}; no window fits")
    return range(history - 1, num_frames - future)


def _merged_class(category_name: str) -> int:
    return OCC3D_CLASSES.index(RAW_TO_MERGED_NAME.get(category_name, "others"))


def boxes_in_frame(anns, categories, ref_ego_to_global) -> tuple[np.ndarray, np.ndarray]:
    """sample_annotation records -> ((A, 7) x, y, z, w, l, h, yaw in the ref ego frame,
    (A,) uint8 Occ3D class)."""
    inv = invert_transform(ref_ego_to_global)
    ref_yaw = pmath.arctan2(ref_ego_to_global[1, 0], ref_ego_to_global[0, 0])
    boxes = np.zeros((len(anns), 7))
    cls = np.zeros(len(anns), np.uint8)
    for j, (a, cat) in enumerate(zip(anns, categories)):
        c = pmath.rotate_rows(np.asarray(a.translation, dtype=np.float64), inv[:3, :3]) + inv[:3, 3]
        R = quat_to_rotmat(a.rotation)
        yaw = pmath.arctan2(R[1, 0], R[0, 0]) - ref_yaw
        boxes[j] = [*c, *a.size, pmath.wrap_angle(yaw)]
        cls[j] = _merged_class(cat)
    return boxes, cls


@dataclass
class SequenceWindow:
    scene_name: str
    sample_tokens: list            # T tokens
    history: int                   # H; the current frame is index H-1
    occ: np.ndarray                # (T, X, Y, Z) uint8
    mask_camera: np.ndarray        # (T, X, Y, Z) uint8
    ego_to_global: np.ndarray      # (T, 4, 4)
    step_displacement: np.ndarray  # (T, 2) into frame t from t-1, in frame t-1
    step_valid: np.ndarray         # (T,) bool (False only for frame 0 at a scene start)
    step_yaw: np.ndarray           # (T,) heading change into frame t
    future_steps: np.ndarray       # (F, 2) = step_displacement[H:]
    future_waypoints: np.ndarray   # (F, 2) cumulative, in the current ego frame
    agent_boxes: np.ndarray        # (F, A, 7) in the current ego frame
    agent_class: np.ndarray        # (F, A) uint8 Occ3D class
    agent_mask: np.ndarray         # (F, A) bool


class SceneSequences:
    """All windows of one split. ``len()`` windows; ``[i]`` a SequenceWindow."""

    def __init__(self, dataset: TinyDataset, history: int | None = None,
                 future: int | None = None, skip_short: bool = False):
        self.ds = dataset
        cfg = dataset.preset.data
        self.history = cfg.history if history is None else history
        self.future = cfg.future if future is None else future
        self.windows = []  # (scene name, dataset index of the current frame)
        for name in dataset.scene_names:
            start, stop = dataset.scene_ranges[name]
            try:
                centres = window_centres(stop - start, self.history, self.future, name)
            except ValueError:
                if skip_short:
                    continue
                raise
            self.windows += [(name, start + c) for c in centres]

    @classmethod
    def from_root(cls, root, preset: Preset, split: str = "train", **kw) -> "SceneSequences":
        return cls(TinyDataset(root, preset, split), **kw)

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, i: int) -> SequenceWindow:
        name, cur = self.windows[i]
        H, F = self.history, self.future
        ds = self.ds
        start, _ = ds.scene_ranges[name]
        idx = list(range(cur - H + 1, cur + F + 1))
        poses = np.stack([ds.ego_to_global(j) for j in idx])
        has_prev = idx[0] > start
        ext = np.concatenate([ds.ego_to_global(idx[0] - 1)[None], poses]) if has_prev else poses
        steps, yaws = step_displacements(ext), relative_yaws(ext)
        if not has_prev:
            steps = np.concatenate([np.zeros((1, 2)), steps])
            yaws = np.concatenate([np.zeros(1), yaws])
        valid = np.ones(len(idx), bool)
        valid[0] = has_prev
        occs = [ds.occupancy(j) for j in idx]
        boxes, classes = [], []
        for j in idx[H:]:
            tok = ds.index[j][2].token
            anns = ds.db.sample_annotations(tok)
            cats = [ds.db.category_of(a).name for a in anns]
            b, c = boxes_in_frame(anns, cats, poses[H - 1])
            boxes.append(b)
            classes.append(c)
        A = max([len(b) for b in boxes] + [0])
        agent_boxes = np.zeros((F, A, 7))
        agent_class = np.zeros((F, A), np.uint8)
        agent_mask = np.zeros((F, A), bool)
        for k, (b, c) in enumerate(zip(boxes, classes)):
            agent_boxes[k, :len(b)] = b
            agent_class[k, :len(c)] = c
            agent_mask[k, :len(b)] = True
        return SequenceWindow(
            scene_name=name, sample_tokens=[ds.index[j][2].token for j in idx], history=H,
            occ=np.stack([o.semantics for o in occs]),
            mask_camera=np.stack([o.mask_camera for o in occs]), ego_to_global=poses,
            step_displacement=steps, step_valid=valid, step_yaw=yaws, future_steps=steps[H:],
            future_waypoints=relative_waypoints(poses, H - 1)[H:], agent_boxes=agent_boxes,
            agent_class=agent_class, agent_mask=agent_mask)
