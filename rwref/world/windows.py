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

import numpy as np

from rwref.data.sequences import SceneSequences, step_displacements

from .tokens_io import TokenSet
from .training import TrainingWindows

__all__ = ["scene_steps", "load_sequences", "token_windows", "window_frames"]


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
