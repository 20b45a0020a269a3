"""An occupancy scene for meshcat: voxels, the ego box, camera frusta, side-by-side panels,
a difference panel, sequences (history + forecast) as an animation, and the legend data.

    scene = OccupancyScene(get_preset("tiny").grid, camera="bev")
    scene.add_panel("ground truth", occ_gt, masks=mask_camera)     # (X, Y, Z) or (T, X, Y, Z)
    scene.add_panel("prediction", occ_pred, masks=mask_camera)
    scene.add_difference("difference", occ_gt, occ_pred, masks=mask_camera)
    scene.add_cameras(K, cam_to_ego, image_hw=(96, 176))
    cmds = scene.commands()          # a list of meshcat command dicts (commands.py)

The same command list feeds the live viewer (``server.MeshcatServer.send_all``) and the
static page (``html_export.export_html``).

Scene tree (what meshcat's control panel lists, each node with a visibility checkbox):

    /meshcat/rwref/<panel>/<class>                    one InstancedMesh per class drawn
    /meshcat/rwref/<panel>/<class>/frame_<k>          ... per frame, for a sequence
    /meshcat/rwref/<panel>/<outcome>[/frame_<k>]      a difference panel (diff.py) has the
                                                      outcomes true_positive, false_positive
                                                      and false_negative instead of classes
    /meshcat/rwref/<panel>/label, caption[/frame_<k>], ego, cameras/cam_<n>

Classes sit above frames so that one checkbox hides a class in every frame. ``<panel>``
is the label with runs of other characters than letters, digits, '-' and '_' turned
into '_' ("ground truth" -> "ground_truth"); class names are ``OCC3D_CLASSES``.

Layout (meshcat's world is z-up, like the ego frame, so ego metres are drawn as they are):
panel k is shifted along y by ``-k * (grid width + margin)`` (so the first panel is on the
left when seen from behind the car), then all panels together are centred on the origin.
Camera presets: ``cameras.py``; legend and page script: ``legend.py``.

A sequence of T frames becomes T nodes per class; an animation toggles their ``visible``
flags so exactly one frame shows at a time, ``1 / dt`` frames per second (2 Hz keyframes
play in real time). Frame k is at time ``(k - history + 1) * dt``: history frames have
t <= 0 (the current frame is t = 0) and forecasts t > 0; each frame's caption says which
("history t = -1.5 s", "forecast t = +3.0 s").
"""

from __future__ import annotations

import re
from typing import NamedTuple

import numpy as np

from ..config import GridConfig
from ..data.classes import OCC3D_CLASSES, OCC3D_PALETTE
from ..eval.occupancy_metrics import check_occupancy

from . import commands as mc
from .cameras import CAMERA_PRESETS, camera_presets
from .diff import difference_codes, difference_layers
from .legend import DIFF_NOTE, legend_entries
from .objects import (EGO_FORWARD_SHIFT, EGO_HEIGHT, EGO_LENGTH, EGO_WIDTH, directional_light,
                      ego_box_object, frustum_segments, line_segments_object, text_object,
                      translation)
from .voxels import check_mask, class_layers

__all__ = ["OccupancyScene", "ego_box_object", "frustum_segments", "EGO_LENGTH", "EGO_WIDTH",
           "EGO_FORWARD_SHIFT", "EGO_HEIGHT", "ROOT", "CAMERA_PATH", "format_time"]

ROOT = "/meshcat/rwref"
CAMERA_PATH = "/Cameras/default/rotated/<object>"


def _node_name(label: str) -> str:
    """A scene-tree path component for a panel label ("ground truth" -> "ground_truth")."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", label).strip("_")
    if not name:
        raise ValueError(f"panel label {label!r} has no letters or digits")
    return name


def format_time(t: float) -> str:
    """Seconds with an explicit sign and unit: "-1.5 s", "0.0 s", "+3.0 s"."""
    return "0.0 s" if abs(t) < 0.05 else f"{t:+.1f} s"


class _Panel(NamedTuple):
    label: str
    name: str
    kind: str                    # "classes" or "difference"
    frames: np.ndarray           # (T, X, Y, Z): class ids, or difference codes (diff.py)
    masks: np.ndarray | None     # (T, X, Y, Z) bool for "classes"; None for "difference"


class OccupancyScene:
    """Builds the meshcat commands of one or more occupancy panels.

    grid    the GridConfig of every panel (range_min, voxel_size, shape)
    margin  gap in metres between side-by-side panels
    dt      seconds between frames of a sequence (0.5 s = the 2 Hz keyframes)
    history number of observed frames (the current one included); None = all frames
            are shown with t = k * dt
    fill    cube edge as a fraction of the voxel size (1 = touching cubes)
    camera  the starting view: "overview", "bev" or "chase" (cameras.py)
    """

    def __init__(self, grid: GridConfig, margin: float = 8.0, dt: float = 0.5,
                 history: int | None = None, palette: np.ndarray = OCC3D_PALETTE,
                 fill: float = 1.0, show_captions: bool = True, camera: str = "overview"):
        if not isinstance(grid, GridConfig):
            raise TypeError(f"grid: expected a GridConfig, got {type(grid).__name__}")
        if not (dt > 0 and margin >= 0):
            raise ValueError(f"need dt > 0 and margin >= 0, got dt={dt}, margin={margin}")
        if camera not in CAMERA_PRESETS:
            raise ValueError(f"camera: expected one of {', '.join(CAMERA_PRESETS)}, got {camera!r}")
        self.grid, self.margin, self.dt, self.history = grid, float(margin), float(dt), history
        self.palette, self.fill, self.show_captions = palette, fill, show_captions
        self.camera = camera
        self.panels: list = []       # _Panel records, left to right
        self.cameras: list = []      # (16, 3) point arrays in the ego frame

    # -- content -------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return max((p.frames.shape[0] for p in self.panels), default=0)

    def _frames(self, label: str, what: str, frames) -> np.ndarray:
        frames = np.asarray(frames)
        if frames.ndim == 3:
            frames = frames[None]
        if frames.ndim != 4:
            raise ValueError(f"panel {label!r}: expected {what} (X, Y, Z) or (T, X, Y, Z), "
                             f"got {frames.shape}")
        for t in range(frames.shape[0]):
            check_occupancy(f"panel {label!r} {what} frame {t}", frames[t], self.grid)
        return frames

    def _masks(self, label: str, masks, shape: tuple) -> np.ndarray | None:
        if masks is None:
            return None
        masks = np.asarray(masks)
        if masks.shape == shape[1:]:                     # one mask for every frame
            masks = np.broadcast_to(masks, shape)
        return check_mask(f"panel {label!r} masks", masks, shape)

    def _add(self, label: str, kind: str, frames: np.ndarray, masks) -> None:
        t_new, t_old = frames.shape[0], self.num_frames
        if t_new > 1 and t_old > 1 and t_new != t_old:
            raise ValueError(f"panel {label!r} has {t_new} frames but earlier panels have {t_old}")
        name = _node_name(label)
        if any(p.name == name for p in self.panels):
            raise ValueError(f"a panel named {label!r} already exists")
        self.panels.append(_Panel(label, name, kind, frames, masks))

    def add_panel(self, label: str, frames: np.ndarray, masks: np.ndarray | None = None) -> None:
        """Add a panel: frames (X, Y, Z) or (T, X, Y, Z) uint8 class ids (17 = free).

        masks (same shape, or one (X, Y, Z) mask for every frame) hide unobserved voxels.
        Every panel with T > 1 must have the same T; a one-frame panel stays on screen.
        """
        frames = self._frames(label, "frames", frames)
        self._add(label, "classes", frames, self._masks(label, masks, frames.shape))

    def add_difference(self, label: str, gt: np.ndarray, pred: np.ndarray,
                       masks: np.ndarray | None = None) -> None:
        """Add a panel of true positives, false positives and false negatives (diff.py).

        gt and pred have the same shape, (X, Y, Z) or (T, X, Y, Z); masks is the ground
        truth's (same shape or (X, Y, Z)): outside it nothing is drawn, as nothing is scored.
        """
        gt, pred = self._frames(label, "gt", gt), self._frames(label, "pred", pred)
        if gt.shape != pred.shape:
            raise ValueError(f"panel {label!r}: the prediction has shape {pred.shape[1:]} x "
                             f"{pred.shape[0]} frames but the ground truth {gt.shape[1:]} x "
                             f"{gt.shape[0]}; the difference needs one prediction per frame")
        masks = self._masks(label, masks, gt.shape)
        codes = np.stack([difference_codes(gt[k], pred[k], self.grid,
                                           None if masks is None else masks[k])
                          for k in range(gt.shape[0])])
        self._add(label, "difference", codes, None)

    def add_cameras(self, K: np.ndarray, cam_to_ego: np.ndarray, image_hw,
                    depth: float = 4.0) -> None:
        """Draw the frusta of N cameras: K (N, 3, 3), cam_to_ego (N, 4, 4), image (H, W)."""
        K, cam_to_ego = np.asarray(K, dtype=np.float64), np.asarray(cam_to_ego, dtype=np.float64)
        if K.ndim == 2:
            K, cam_to_ego = K[None], cam_to_ego[None]
        if K.shape[1:] != (3, 3) or cam_to_ego.shape != (K.shape[0], 4, 4):
            raise ValueError(f"cameras: expected K (N, 3, 3) and cam_to_ego (N, 4, 4), got "
                             f"{K.shape} and {cam_to_ego.shape}")
        for n in range(K.shape[0]):
            self.cameras.append(frustum_segments(K[n], cam_to_ego[n], image_hw, depth))

    # -- geometry of the layout ----------------------------------------------------------
    def panel_offsets(self) -> np.ndarray:
        """y offset of each panel's ego origin, (P,) metres (the row is centred on 0)."""
        lo, hi = self.grid.range_min[1], self.grid.range_max[1]
        pitch = (hi - lo) + self.margin
        k = np.arange(len(self.panels), dtype=np.float64)
        centre_shift = (lo + hi) / 2                      # centre of one grid in its own frame
        return -k * pitch + (len(self.panels) - 1) / 2 * pitch - centre_shift

    def frame_time(self, k: int) -> float:
        h = 1 if self.history is None else self.history
        return (k - (h - 1)) * self.dt

    def camera_presets(self) -> dict:
        """``{name: (position (3,), target (3,))}`` in the world frame (cameras.py)."""
        return camera_presets(self.grid, len(self.panels), self.margin)

    def default_camera_position(self) -> np.ndarray:
        """Behind and above the row of panels, far enough to see all of them (world frame)."""
        return self.camera_presets()["overview"][0]

    # -- the commands ----------------------------------------------------------------------
    def _frame_caption(self, k: int) -> str:
        """The time of frame k, signed and with its unit, and whether it is observed."""
        t = self.frame_time(k)
        if self.history is None:
            return f"frame {k}  t = {format_time(t)}"
        return f"{'forecast' if t > 0 else 'history'}  t = {format_time(t)}"

    def _caption_matrix(self, row: int) -> np.ndarray:
        """Pose of caption ``row`` (0 = panel label, 1 = frame time): flat on the ground
        behind the grid, readable from behind; text right = ego -y, text up = ego +x."""
        g = self.grid
        size = self._caption_size()
        m = np.array([[0.0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        m[:3, 3] = (g.range_min[0] - (0.12 + 0.14 * row) * size,
                    (g.range_min[1] + g.range_max[1]) / 2, g.range_min[2] - 0.05)
        return m

    def _caption_size(self) -> float:
        return 0.5 * (self.grid.range_max[1] - self.grid.range_min[1])

    def _layers(self, panel: _Panel, k: int) -> dict:
        """``{node name: InstancedMesh JSON}`` of frame k of a panel."""
        mesh_name = f"{panel.name}/{k}"
        if panel.kind == "difference":
            return difference_layers(panel.frames[k], self.grid, name=mesh_name, fill=self.fill)
        mask = None if panel.masks is None else panel.masks[k]
        layers = class_layers(panel.frames[k], self.grid, mask, self.palette, name=mesh_name,
                              fill=self.fill)
        return {OCC3D_CLASSES[c]: obj for c, obj in layers.items()}

    def _camera_commands(self, camera_position) -> tuple:
        presets = self.camera_presets()
        if camera_position is None:
            pos = presets[self.camera][0]
        else:
            pos = np.asarray(camera_position, dtype=np.float64)
            if pos.shape != (3,) or not np.all(np.isfinite(pos)):
                raise ValueError(f"camera_position: expected 3 finite numbers, "
                                 f"got {camera_position!r}")
            presets = {**presets, "custom": (pos, np.zeros(3))}
        # The camera hangs under /Cameras/default/rotated (a +90 deg turn about x), so a
        # world point (x, y, z) is (x, z, -y) in its local frame.
        cmds = [mc.set_property(CAMERA_PATH, "position", [float(pos[0]), float(pos[2]),
                                                          float(-pos[1])]),
                mc.set_property(CAMERA_PATH, "far", float(20 * np.linalg.norm(pos) + 100))]
        cams = {n: {"position": [float(v) for v in p], "target": [float(v) for v in t]}
                for n, (p, t) in presets.items()}
        return cmds, cams, ("custom" if camera_position is not None else self.camera)

    def commands(self, camera_position=None) -> list:
        """The full list of meshcat command dicts (viewer setup first, animation last)."""
        if not self.panels:
            raise ValueError("OccupancyScene: add at least one panel before building commands")
        cmds = [
            # A neutral grey background: the default sky blue has the hue of the "car" colour.
            mc.set_property("/Background", "top_color", [0.96, 0.96, 0.96]),
            mc.set_property("/Background", "bottom_color", [0.80, 0.80, 0.82]),
            mc.set_property("/Grid", "visible", False),      # a 20 m helper grid at z = 0
            mc.set_property("/Axes", "visible", False),
            # meshcat's default lights sit within 10 m of the origin; add a sun for 80 m grids.
            mc.set_object("/Lights/Sun", directional_light("sun", (-30.0, 20.0, 100.0), 0.55)),
        ]
        camera_cmds, cams, camera = self._camera_commands(camera_position)
        cmds += camera_cmds
        t_frames = self.num_frames
        body, hidden, clips, classes = [], [], [], set()
        for panel, y in zip(self.panels, self.panel_offsets()):
            base = f"{ROOT}/{panel.name}"
            body.append(mc.set_transform(base, translation(0.0, float(y), 0.0)))
            n_frames = panel.frames.shape[0]
            for k in range(n_frames):
                layers = self._layers(panel, k)
                if panel.kind == "classes":
                    classes |= {OCC3D_CLASSES.index(n) for n in layers}
                captions = {}
                if self.show_captions and n_frames > 1:
                    captions["caption"] = text_object(
                        self._frame_caption(k), self._caption_size(), self._caption_matrix(1),
                        name=f"{panel.name}/{k}/caption", font_size=40)
                for node, obj in {**layers, **captions}.items():
                    path = f"{base}/{node}" if n_frames == 1 else f"{base}/{node}/frame_{k:03d}"
                    body.append(mc.set_object(path, obj))
                    if n_frames > 1:
                        if k > 0:
                            hidden.append(mc.set_property(path, "visible", False))
                        clips.append({"path": path, "clip": self._visibility_clip(k, t_frames)})
            if self.show_captions:
                body.append(mc.set_object(f"{base}/label", text_object(
                    panel.label, self._caption_size(), self._caption_matrix(0),
                    name=f"{panel.name}/label", font_size=40)))
            body.append(mc.set_object(f"{base}/ego", ego_box_object(name=f"{panel.name}/ego")))
            for n, pts in enumerate(self.cameras):
                body.append(mc.set_object(f"{base}/cameras/cam_{n}",
                                          line_segments_object(pts, name=f"{panel.name}/cam_{n}")))
        has_diff = any(p.kind == "difference" for p in self.panels)
        info = {"legend": legend_entries(classes, self.palette, with_difference=has_diff),
                "notes": [DIFF_NOTE] if has_diff else [], "cameras": cams, "camera": camera}
        # The page script (legend.py) reads this; meshcat itself just stores it.
        cmds.append(mc.set_property(ROOT, "userData", {"rwref": info}))
        cmds += body + hidden
        if clips:
            cmds.append(mc.set_animation(clips, play=True, repetitions=10_000))
        return cmds

    def _visibility_clip(self, k: int, t_frames: int) -> dict:
        """A three.js clip switching frame k on during [k, k+1) (in frames), off elsewhere.

        Keys at integer frames 0..T; the clip's ``fps`` turns frames into seconds. The key
        at T repeats frame T-1's state so the last frame stays up for a full period.
        """
        keys = [{"time": i, "value": bool(i == k or (i == t_frames and k == t_frames - 1))}
                for i in range(t_frames + 1)]
        return {"fps": 1.0 / self.dt, "name": "default",
                "tracks": [{"name": ".visible", "type": "boolean", "keys": keys}]}

