"""``rwref export gaussians``: one sample's Img2Occ Gaussians as an Inria 3DGS PLY.

    rwref export gaussians RUN/checkpoint.npz --data DIR --token T --out scene.ply
        [--camera CAM_FRONT|0..5] [--min-opacity P] [--colour argmax|blend]

What is exported. Img2Occ (``rwref/img2occ/anchors.py``) puts one Gaussian at
the centre mu_n of every voxel anchor n, with identity rotation, standard
deviations sigma_n = voxel * exp(log_scale + b tanh(s_n / b)) (view-independent)
and, for camera v, opacity o_vn = sigmoid(density_n + m_0(n, v)) and class
probabilities p_vn = softmax(sem_n + m_{1..17}(n, v)), where m is the anchor MLP
of the view direction and distance. A PLY holds one opacity per Gaussian, so:

* default (no ``--camera``): the view-independent Gaussians, the ones the 3D
  labels are made of (``predict.py``): opacity sigmoid(density_n) (stored logit:
  density_n itself, exact), class argmax sem_n. Anchors: those inside the
  rendering frustum of at least one camera (``geometry.gaussian_frustum``), i.e.
  every anchor that ever spawns a Gaussian.
* ``--camera v``: exactly what camera v hands to the rasterizer: its frustum
  anchors, o_vn and p_vn from the anchor MLP. With the default ``--min-opacity``
  = 1/255 this is the renderer's own pruning (``model.py``: o < 1/255 cannot
  pass the compositor's alpha test), so the file holds the same Gaussians.

Pruning: only Gaussians with opacity >= ``--min-opacity`` (default 1/255) are
written; free voxels have opacity ~0 and would only slow a viewer down.

Colour: ``argmax`` (default) gives each Gaussian the Occ3D palette colour
(``rwref.data.classes.OCC3D_PALETTE``) of its most probable class 0..16;
``blend`` the probability-weighted mean sum_c p_c palette_c of those 17 colours
(p renormalised over 0..16; free has no colour, its channel is the background).

Frame: the ego frame of the sample's LIDAR_TOP keyframe, the frame the Gaussians
live in (DESIGN.md §4): x forward, y left, z up, metres, the occupancy grid's
range (Occ3D: [-40, 40] x [-40, 40] x [-1, 5.4]). The header's comments give the
sample's ego_to_global matrix, to place several samples in one world frame.
Many 3DGS viewers assume a y-down (COLMAP) camera frame; rotate the scene in the
viewer so that +z points up.
"""

from __future__ import annotations

import os
import sys
from typing import NamedTuple

import numpy as np

from ..cli_args import unit_float
from ..core.atomic import is_inside
from ..splat.composite import ALPHA_MIN
from .gaussians_ply import opacity_to_logit, scale_to_log, write_gaussians_ply

__all__ = ["register", "run_export_gaussians", "SampleGaussians", "sample_gaussians",
           "gaussian_colours", "load_sample_inputs", "export_gaussians"]

COMMAND = "export gaussians"


class SampleGaussians(NamedTuple):
    """N Gaussians of one sample (before pruning), ego frame."""
    means: np.ndarray            # (N, 3) voxel centres, metres
    quats_wxyz: np.ndarray       # (N, 4) identity
    scales: np.ndarray           # (N, 3) standard deviations sigma, metres
    log_scales: np.ndarray       # (N, 3) ln sigma
    opacities: np.ndarray        # (N,)
    opacity_logits: np.ndarray   # (N,)
    probs: np.ndarray            # (N, 17) class probabilities over 0..16
    anchor: np.ndarray           # (N,) flat voxel index (C order over [x, y, z])


def gaussian_colours(probs: np.ndarray, mode: str = "argmax") -> np.ndarray:
    """(N, 17) class probabilities -> (N, 3) RGB in [0, 1] from OCC3D_PALETTE / 255:
    ``argmax``: palette[argmax_c p_c]; ``blend``: sum_c p_c palette_c / sum_c p_c."""
    from ..data.classes import OCC3D_PALETTE
    pal = OCC3D_PALETTE[:probs.shape[1]].astype(np.float64) / 255.0
    if mode == "argmax":
        return pal[np.argmax(probs, axis=1)]
    if mode == "blend":
        p = np.asarray(probs, np.float64)
        return np.clip(p @ pal / np.sum(p, axis=1, keepdims=True), 0.0, 1.0)
    raise ValueError(f"colour mode: expected 'argmax' or 'blend', got {mode!r}")


def sample_gaussians(model, inputs, camera: int | None = None) -> SampleGaussians:
    """The Gaussians of one sample (module docstring): view-independent, or those of ``camera``."""
    from ..nn.activations import stable_sigmoid
    from ..nn.softmax import stable_softmax
    from ..img2occ.voxel_head import NUM_SEM_CLASSES
    geom = inputs.geometry
    vout, _ = model.volume_forward(inputs)
    N = vout.density_logit.size
    dens = vout.density_logit.reshape(N)
    sem = vout.sem_logits.reshape(NUM_SEM_CLASSES, N).T
    scl = vout.scale_logits.reshape(3, N).T
    vox = model.spec.voxel_size
    if camera is None:
        idx = np.nonzero(geom.frustum.any(axis=0))[0]
        logits = dens[idx].astype(np.float64)
        opac = stable_sigmoid(dens[idx])
        probs = stable_softmax(sem[idx], axis=1)
        sigma = model.anchors.scales(vox, scl[idx])
    else:
        V = geom.frustum.shape[0]
        if not 0 <= camera < V:
            raise ValueError(f"--camera: expected a camera index 0..{V - 1}, got {camera}")
        idx = np.nonzero(geom.frustum[camera])[0]
        feat = vout.features.reshape(vout.features.shape[0], N).T
        rel = (geom.centres[idx] - geom.cam_centres[camera]).astype(dens.dtype)
        (opac, col, sigma), _ = model.anchors.forward(dens[idx], sem[idx], scl[idx], feat[idx],
                                                      rel, vox)
        logits = opacity_to_logit(opac)
        probs = col[:, :NUM_SEM_CLASSES]
    n = idx.size
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))       # Img2Occ's Gaussians are not rotated
    return SampleGaussians(geom.centres[idx], quats, sigma, scale_to_log(sigma), opac, logits,
                           probs, idx)


def load_sample_inputs(model, meta: dict, data_root, token: str):
    """-> (Img2OccInputs, ego_to_global (4, 4), scene name) of sample ``token``."""
    from ..config import get_preset
    from ..data.dataset import TinyDataset
    from ..img2occ.inputs import prepare_inputs
    from ..img2occ.previous_frame import with_previous_frame
    root = os.fspath(data_root)
    _check_data(root)
    ds = TinyDataset(root, get_preset(meta["preset"]), "all")
    hits = [i for i, (_, _, rec) in enumerate(ds.index) if rec.token == token]
    if not hits:
        raise ValueError(f"--token {token!r}: no such sample in {root} ({len(ds)} samples; "
                         f"the tokens are the keys of annotations.json's scene_infos)")
    i = hits[0]
    images, K, c2e = ds.cameras(i)
    inputs = prepare_inputs(model.spec, images, K, c2e, model.dtype)
    inputs = with_previous_frame(inputs, ds, i, model.spec)     # stereo models
    return inputs, ds.ego_to_global(i), ds.index[i][0]


def _check_data(root: str) -> None:
    if not os.path.isdir(root) or not os.path.isfile(os.path.join(root, "annotations.json")):
        raise ValueError(f"--data {root}: not a data set folder (no annotations.json; make one "
                         f"with `rwref data synth` or `rwref data convert`)")


def _camera_index(text: str | None) -> int | None:
    from ..data.recording import CAMERA_NAMES
    if text is None:
        return None
    if text.isdigit():
        return int(text)
    if text.upper() in CAMERA_NAMES:
        return CAMERA_NAMES.index(text.upper())
    raise ValueError(f"--camera: expected a camera name ({', '.join(CAMERA_NAMES)}) or an "
                     f"index 0..{len(CAMERA_NAMES) - 1}, got {text!r}")


def _check_out(out: str, data_root: str, checkpoint: str) -> None:
    """Refuse an --out that would overwrite an input or is no file name."""
    if not out.lower().endswith(".ply"):
        raise ValueError(f"--out {out}: name a .ply file (viewers pick the format by it)")
    if os.path.isdir(out):
        raise ValueError(f"--out {out} is a folder; name a file such as scene.ply")
    if is_inside(out, data_root):
        raise ValueError(f"--out {out} lies inside the data set {data_root}; write the PLY "
                         f"elsewhere")
    if os.path.exists(checkpoint) and os.path.realpath(out) == os.path.realpath(checkpoint):
        raise ValueError(f"--out {out} is the checkpoint; writing would replace it")


def export_gaussians(checkpoint, data_root, token: str, out, min_opacity: float = ALPHA_MIN,
                     camera: int | None = None, colour: str = "argmax") -> dict:
    """Write sample ``token``'s Gaussians to ``out``; returns a summary dict
    (written, candidates, camera, checkpoint, token, scene)."""
    from ..img2occ.run_files import load_img2occ
    checkpoint, data_root, out = os.fspath(checkpoint), os.fspath(data_root), os.fspath(out)
    if colour not in ("argmax", "blend"):
        raise ValueError(f"--colour: expected 'argmax' or 'blend', got {colour!r}")
    _check_data(data_root)
    _check_out(out, data_root, checkpoint)
    model, meta = load_img2occ(checkpoint)
    inputs, e2g, scene = load_sample_inputs(model, meta, data_root, token)
    g = sample_gaussians(model, inputs, camera)
    keep = g.opacities >= min_opacity
    n = int(keep.sum())
    if n == 0:
        raise ValueError(f"no Gaussian of sample {token} has opacity >= {min_opacity:g} "
                         f"(the largest is {float(g.opacities.max(initial=0)):.3g}); "
                         f"lower --min-opacity")
    view = "view-independent (labels)" if camera is None else f"camera {camera}"
    comments = [f"rwref Img2Occ Gaussians of sample {token} (scene {scene}), {view}",
                f"checkpoint {os.path.basename(checkpoint)} step {meta.get('step')} "
                f"preset {meta.get('preset')}, opacity >= {min_opacity:g}, colour {colour}",
                "frame ego at the LIDAR_TOP keyframe: x forward, y left, z up, metres",
                "ego_to_global " + " ".join(f"{v:.9g}" for v in np.asarray(e2g).reshape(-1))]
    write_gaussians_ply(out, g.means[keep], g.quats_wxyz[keep], g.log_scales[keep],
                        g.opacity_logits[keep], gaussian_colours(g.probs[keep], colour),
                        comments=comments)
    return {"written": n, "candidates": int(g.opacities.size), "camera": camera,
            "checkpoint": checkpoint, "token": token, "scene": scene, "out": out}


# ----------------------------------------------------------------------------- CLI

def register(subparsers) -> None:
    """Add ``gaussians`` to the ``rwref export`` sub-parsers."""
    p = subparsers.add_parser("gaussians", help="one sample's Img2Occ Gaussians as a 3DGS PLY",
                              description="Write one sample's Img2Occ Gaussians as an Inria 3D "
                              "Gaussian Splatting PLY (SH degree 0, ego frame: x forward, "
                              "y left, z up, metres), for any 3DGS viewer.")
    p.add_argument("checkpoint", metavar="CKPT", help="Img2Occ RUN_DIR/checkpoint.npz")
    p.add_argument("--data", required=True, help="data set folder holding the sample")
    p.add_argument("--token", required=True, help="sample token (a key of annotations.json)")
    p.add_argument("--out", required=True, metavar="OUT.ply", help="the PLY file to write")
    p.add_argument("--camera", default=None,
                   help="export what this camera renders (name or index; view-dependent "
                        "opacity), default: the view-independent Gaussians of the labels")
    p.add_argument("--min-opacity", type=unit_float, default=ALPHA_MIN,
                   help="write only Gaussians at least this opaque (default 1/255, the "
                        "renderer's own cut)")
    p.add_argument("--colour", choices=("argmax", "blend"), default="argmax",
                   help="palette colour of the argmax class, or the probability-weighted blend")
    p.set_defaults(func=run_export_gaussians)


def _error(msg: str) -> int:
    print(f"rwref {COMMAND}: error: {msg}", file=sys.stderr)
    return 2


def run_export_gaussians(args) -> int:
    try:
        res = export_gaussians(args.checkpoint, args.data, args.token, args.out,
                               args.min_opacity, _camera_index(args.camera), args.colour)
    except (ValueError, TypeError, FileNotFoundError) as e:   # bad input: one line, no traceback
        return _error(str(e))
    except OSError as e:                       # an unwritable --out place, a full disk
        return _error(f"could not write {args.out}: {e.strerror or e}")
    print(f"wrote {res['written']} of {res['candidates']} Gaussians of sample {res['token']} "
          f"to {res['out']} (3DGS PLY, SH degree 0, ego frame)")
    return 0
