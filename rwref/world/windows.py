"""Training windows for the world model: scene tokens + ego displacements from a data set.

A window is H + F consecutive keyframes of one scene (``rwref.data.sequences``:
history H = 5 with the current frame last, future F = 6), T = 11 frames in all. For
every frame the world model needs

    indices[t]    (G, h, w)   the frozen tokenizer's code indices (``TokenSet``)
    prev_disp[t]  (2,)        the ego's displacement into frame t, in the ego frame of t-1
    valid[t]                  False for the first frame of a scene (no previous pose)

The displacements come from the LIDAR_TOP ego poses (``step_displacements``) and are
computed once per scene, so building the training set reads no occupancy at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..data.sequences import SceneSequences, step_displacements

from .tokens_io import TokenSet

__all__ = ["TrainingWindows", "scene_steps", "load_sequences", "token_windows", "window_frames"]


@dataclass
class TrainingWindows:
    """N windows of T frames: the arrays one training step samples from."""
    indices: np.ndarray          # (N, T, G, h, w) int
    prev_disp: np.ndarray        # (N, T, 2) displacement into each frame, metres
    valid: np.ndarray            # (N, T) bool: prev_disp[t] exists (False at a scene start)

    def __post_init__(self):
        if self.indices.ndim != 5 or self.indices.dtype.kind not in "iu":
            raise ValueError(f"TrainingWindows.indices: expected (N, T, G, h, w) integers, got "
                             f"{self.indices.dtype} {self.indices.shape}")
        N, T = self.indices.shape[:2]
        if self.prev_disp.shape != (N, T, 2) or self.valid.shape != (N, T):
            raise ValueError(f"TrainingWindows: prev_disp {self.prev_disp.shape} / valid "
                             f"{self.valid.shape} do not match indices (N={N}, T={T})")
        if N < 1 or T < 2:
            raise ValueError(f"TrainingWindows: need >= 1 window of >= 2 frames, got N={N}, T={T}")

    def __len__(self) -> int:
        return self.indices.shape[0]

    def batch(self, which) -> dict:
        which = np.asarray(which)
        return {"indices": self.indices[which].astype(np.int64),
                "prev_disp": self.prev_disp[which], "valid": self.valid[which]}


def load_sequences(ds, history: int, future: int) -> SceneSequences:
    """SceneSequences of a split, with a clear error when scenes are too short."""
    try:
        seqs = SceneSequences(ds, history, future)
    except ValueError as exc:
        raise ValueError(f"{ds.root} ({ds.split}): {exc}. The world model needs scenes of at "
                         f"least history + future = {history + future} keyframes; make a data "
                         f"set with longer scenes first (e.g. `rwref data synth --preset tiny "
                         f"--out DIR`)") from None
    if len(seqs) == 0:
        raise ValueError(f"{ds.root} ({ds.split}): no window of {history + future} frames")
    return seqs


def scene_steps(ds, scene: str) -> tuple[np.ndarray, np.ndarray]:
    """(n, 2) displacement into each keyframe of ``scene`` and (n,) validity (False at frame 0)."""
    start, stop = ds.scene_ranges[scene]
    poses = np.stack([ds.ego_to_global(j) for j in range(start, stop)])
    steps = np.concatenate([np.zeros((1, 2)), step_displacements(poses)])
    valid = np.ones(stop - start, bool)
    valid[0] = False
    return steps, valid


def window_frames(seqs: SceneSequences, i: int) -> tuple[str, list]:
    """(scene name, dataset indices of its T frames) of window ``i``."""
    name, cur = seqs.windows[i]
    return name, list(range(cur - seqs.history + 1, cur + seqs.future + 1))


def token_windows(tokens: TokenSet, seqs: SceneSequences) -> TrainingWindows:
    """Every window of ``seqs`` as arrays: indices (N, T, G, h, w), prev_disp, valid."""
    ds = seqs.ds
    steps = {}
    idx, disp, valid = [], [], []
    for i in range(len(seqs)):
        name, frames = window_frames(seqs, i)
        if name not in steps:
            steps[name] = scene_steps(ds, name)
        start = ds.scene_ranges[name][0]
        local = np.asarray(frames) - start
        idx.append(tokens.frames([ds.index[j][2].token for j in frames]))
        disp.append(steps[name][0][local])
        valid.append(steps[name][1][local])
    return TrainingWindows(np.stack(idx).astype(np.int16), np.stack(disp).astype(np.float32),
                           np.stack(valid))
