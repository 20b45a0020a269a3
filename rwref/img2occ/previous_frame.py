"""The previous keyframe of a stereo model's input (``ModelSpec.stereo``, ``stereo_head.py``).

    inputs = sample_inputs(dataset, i, spec)              # cameras of sample i (+ previous)
    inputs = with_previous_frame(inputs, dataset, i, spec)   # inputs made some other way

Which frame. The previous keyframe of sample t is t - 1 of the same scene (the scene's
index range as ``multiframe.load_neighbours`` finds it: ``dataset.scene_ranges`` of the
sample's scene); a keyframe of another scene is never used. The first keyframe of a
scene has none: it is paired with itself, x_prev = x and T = identity, as BEVStereo4D
does. Then every depth hypothesis reads the pixel's own features and the cost
(1/C) |f|^2 is the same for every bin: it carries no depth evidence, and the depth head
is the monocular one plus a depth-independent term.

Poses. The camera-to-camera transform, current camera v -> previous camera v, from the
cameras' camera -> ego transforms C_t, C_s (``TinyDataset.cameras``: the camera's own
ego pose folded into its keyframe's) and the keyframes' ego -> global poses E_t, E_s:

    T_prev_from_cur[v] = (E_t^-1 E_s C_{s,v})^-1 C_{t,v}

the inner factor is the previous camera in frame t's ego frame, derived exactly as the
neighbour cameras of ``multiframe.neighbour_views`` (``cameras_in_frame_t``). A point at
depth d on a current camera ray lands at T X in the previous camera (``stereo_cost.py``).
The cost warps with one K per camera, so both frames must have the same intrinsics (they
do within a nuScenes scene: one calibrated_sensor record per camera); otherwise a
ValueError names K.

A monocular model takes the inputs unchanged (``with_previous_frame`` returns them as they
are and reads nothing), so every caller can go through these functions.
"""

from __future__ import annotations

import numpy as np

from ..core.checks import check_array
from ..data.transforms import check_rigid, compose
from .geometry import image_tensor, viewmats_from_cam_to_ego
from .inputs import Img2OccInputs, PreviousFrame, check_cameras, prepare_inputs
from .multiframe import cameras_in_frame_t

__all__ = ["previous_index", "camera_motion", "with_previous_frame", "sample_inputs"]


def previous_index(dataset, i: int) -> int:
    """The sample index of sample ``i``'s previous keyframe in its scene; ``i`` itself
    for the first keyframe of a scene (module docstring)."""
    if not 0 <= i < len(dataset):
        raise ValueError(f"sample {i}: out of range for {len(dataset)} samples")
    start, end = dataset.scene_ranges[dataset.index[i][0]]
    if not start <= i < end:
        raise ValueError(f"sample {i} is not in its scene's range [{start}, {end})")
    return i - 1 if i > start else i


def camera_motion(cam_to_ego_cur, cam_to_ego_prev, ego_to_global_cur,
                  ego_to_global_prev) -> np.ndarray:
    """(V, 4, 4) float64 T_prev_from_cur = (E_t^-1 E_s C_s)^-1 C_t per camera (module
    docstring). cam_to_ego_* (V, 4, 4) camera -> ego of each frame, ego_to_global_* (4, 4)."""
    c2e_t = np.asarray(cam_to_ego_cur, np.float64)
    c2e_s = np.asarray(cam_to_ego_prev, np.float64)
    dims = check_array("cam_to_ego (current keyframe)", c2e_t, ("V", 4, 4))
    check_array("cam_to_ego (previous keyframe)", c2e_s, ("V", 4, 4), dims)
    check_rigid("ego_to_global (current keyframe)", ego_to_global_cur)
    check_rigid("ego_to_global (previous keyframe)", ego_to_global_prev)
    for v in range(dims["V"]):
        check_rigid(f"cam_to_ego (current keyframe, camera {v})", c2e_t[v])
        check_rigid(f"cam_to_ego (previous keyframe, camera {v})", c2e_s[v])
    prev_from_ego_t = viewmats_from_cam_to_ego(
        cameras_in_frame_t(c2e_s, ego_to_global_cur, ego_to_global_prev))
    return np.stack([compose(p, c) for p, c in zip(prev_from_ego_t, c2e_t)])


def with_previous_frame(inputs: Img2OccInputs, dataset, i: int, spec) -> Img2OccInputs:
    """``inputs`` of dataset sample ``i`` with its previous keyframe attached
    (``inputs.previous``: its images as the network input in x's dtype, and
    T_prev_from_cur) when ``spec.stereo``; unchanged for a monocular spec."""
    if not spec.stereo:
        return inputs
    j = previous_index(dataset, i)
    V = inputs.x.shape[0]
    if j == i:                         # the first keyframe of its scene: itself, not moved
        return inputs._replace(previous=PreviousFrame(inputs.x, np.tile(np.eye(4), (V, 1, 1))))
    images, K, c2e = dataset.cameras(j)
    what = f"previous keyframe (sample {j}) of sample {i}"
    try:
        check_cameras(spec, images, K, c2e)
    except ValueError as exc:
        raise ValueError(f"{exc} ({what})") from None
    K_cur, c2e_cur = dataset.calibration(i)
    if not np.allclose(np.asarray(K, np.float64), np.asarray(K_cur, np.float64),
                       rtol=1e-9, atol=1e-9):
        raise ValueError(f"K ({what}): the intrinsics differ from the current keyframe's; "
                         f"the stereo cost warps with one K per camera")
    T = camera_motion(c2e_cur, c2e, dataset.ego_to_global(i), dataset.ego_to_global(j))
    return inputs._replace(previous=PreviousFrame(image_tensor(images, inputs.x.dtype), T))


def sample_inputs(dataset, i: int, spec, dtype=np.float32) -> Img2OccInputs:
    """The model inputs of dataset sample ``i``: its cameras (``dataset.cameras(i)``)
    and, for a stereo ``spec``, its previous keyframe (``with_previous_frame``)."""
    images, K, c2e = dataset.cameras(i)
    return with_previous_frame(prepare_inputs(spec, images, K, c2e, dtype), dataset, i, spec)
