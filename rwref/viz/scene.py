"""An occupancy scene for meshcat: voxels, the ego box, camera frusta, side-by-side panels,
and sequences (history + forecast) as an animation.

    scene = OccupancyScene(get_preset("tiny").grid)
    scene.add_panel("ground truth", occ_gt, masks=mask_camera)     # (X, Y, Z) or (T, X, Y, Z)
    scene.add_panel("prediction", occ_pred)
    scene.add_cameras(K, cam_to_ego, image_hw=(96, 176))
    cmds = scene.commands()          # a list of meshcat command dicts (commands.py)

The same command list feeds the live viewer (``server.MeshcatServer.send_all``) and the
static page (``html_export.export_html``).

Layout (meshcat's world is z-up, like the ego frame, so ego metres are drawn as they are):
panel k is shifted along y by ``-k * (grid width + margin)`` (so the first panel is on the
left when seen from behind the car), then all panels together are centred on the origin,
where the viewer's orbit controls look.

A sequence of T frames becomes T groups per panel; an animation toggles their ``visible``
flags so exactly one frame shows at a time, ``1 / dt`` frames per second (2 Hz keyframes
play in real time). Frame k is at time ``(k - history + 1) * dt``: history frames have
t <= 0 (the current frame is t = 0) and forecasts t > 0.
"""

from __future__ import annotations

import re

import numpy as np

from rwref.config import GridConfig
from rwref.data.classes import OCC3D_PALETTE

from . import commands as mc
from .voxels import check_mask, check_occupancy, occupancy_object

__all__ = ["OccupancyScene", "ego_box_object", "frustum_segments", "EGO_LENGTH", "EGO_WIDTH",
           "EGO_FORWARD_SHIFT", "EGO_HEIGHT", "ROOT"]

# The ego box of the collision metric (DESIGN.md §4 "Metrics"): 4.084 m x 1.85 m, its centre
# 0.5 m ahead of the ego origin. Its height only matters for the picture.
EGO_LENGTH = 4.084
EGO_WIDTH = 1.85
EGO_FORWARD_SHIFT = 0.5
EGO_HEIGHT = 1.6

ROOT = "/meshcat/rwref"
CAMERA_PATH = "/Cameras/default/rotated/<object>"


def _metadata() -> dict:
    return {"version": 4.5, "type": "Object"}


def _translation(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def _column_major(m: np.ndarray) -> list:
    return [float(v) for v in np.asarray(m, dtype=np.float64).T.reshape(-1)]


def ego_box_object(name: str = "ego", color: int = 0x3A3A3A) -> dict:
    """A solid box for the ego car, ego frame: centre (0.5, 0, h/2), size 4.084 x 1.85 x h."""
    geometry_id, material_id = mc.stable_uuid(name, "geometry"), mc.stable_uuid(name, "material")
    return {
        "metadata": _metadata(),
        "geometries": [{"uuid": geometry_id, "type": "BoxGeometry", "width": EGO_LENGTH,
                        "height": EGO_WIDTH, "depth": EGO_HEIGHT}],
        "materials": [{"uuid": material_id, "type": "MeshLambertMaterial", "color": color}],
        "object": {"uuid": mc.stable_uuid(name, "object"), "type": "Mesh", "name": name,
                   "geometry": geometry_id, "material": material_id,
                   "matrix": _column_major(_translation(EGO_FORWARD_SHIFT, 0.0, EGO_HEIGHT / 2))},
    }


def frustum_segments(K: np.ndarray, cam_to_ego: np.ndarray, image_hw, depth: float) -> np.ndarray:
    """Line segments of one camera frustum in the ego frame: (16, 3) points = 8 segments.

    The image corners (0, 0), (W, 0), (W, H), (0, H) (pixel-edge coordinates) are lifted to
    camera z = ``depth`` with K^-1 [u, v, 1]^T * depth (OpenCV camera: x right, y down,
    z forward), then mapped to the ego frame by ``cam_to_ego``. Segments: apex -> each
    corner, then the four edges of the far rectangle.
    """
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(cam_to_ego, dtype=np.float64)
    if K.shape != (3, 3) or T.shape != (4, 4):
        raise ValueError(f"frustum: expected K (3, 3) and cam_to_ego (4, 4), got {K.shape}, {T.shape}")
    h, w = image_hw
    corners_px = np.array([[0, 0, 1], [w, 0, 1], [w, h, 1], [0, h, 1]], dtype=np.float64)
    corners_cam = (np.linalg.solve(K, corners_px.T).T) * depth           # (4, 3), z = depth
    corners = corners_cam @ T[:3, :3].T + T[:3, 3]
    apex = T[:3, 3]
    pts = []
    for i in range(4):
        pts += [apex, corners[i]]
    for i in range(4):
        pts += [corners[i], corners[(i + 1) % 4]]
    return np.array(pts)


def _line_segments_object(points: np.ndarray, name: str, color: int = 0x000000) -> dict:
    geometry_id, material_id = mc.stable_uuid(name, "geometry"), mc.stable_uuid(name, "material")
    return {
        "metadata": _metadata(),
        "geometries": [{"uuid": geometry_id, "type": "BufferGeometry", "data": {"attributes": {
            "position": {"itemSize": 3, "type": "Float32Array", "normalized": False,
                         "array": np.asarray(points, dtype=np.float32).reshape(-1)}}}}],
        "materials": [{"uuid": material_id, "type": "LineBasicMaterial", "color": color}],
        "object": {"uuid": mc.stable_uuid(name, "object"), "type": "LineSegments", "name": name,
                   "geometry": geometry_id, "material": material_id},
    }


def _text_object(text: str, size: float, matrix: np.ndarray, name: str) -> dict:
    """A flat square with ``text`` painted in its middle (meshcat's "_text" canvas texture)."""
    geometry_id, material_id = mc.stable_uuid(name, "geometry"), mc.stable_uuid(name, "material")
    texture_id = mc.stable_uuid(name, "texture")
    return {
        "metadata": _metadata(),
        "geometries": [{"uuid": geometry_id, "type": "PlaneGeometry", "width": size,
                        "height": size}],
        "textures": [{"uuid": texture_id, "type": "_text", "text": text, "font_size": 28,
                      "font_face": "sans-serif"}],
        "materials": [{"uuid": material_id, "type": "MeshBasicMaterial", "color": 0xFFFFFF,
                       "map": texture_id, "transparent": True, "side": 2}],
        "object": {"uuid": mc.stable_uuid(name, "object"), "type": "Mesh", "name": name,
                   "geometry": geometry_id, "material": material_id,
                   "matrix": _column_major(matrix)},
    }


def _directional_light(name: str, position, intensity: float) -> dict:
    return {"metadata": _metadata(),
            "object": {"uuid": mc.stable_uuid(name, "object"), "type": "DirectionalLight",
                       "name": name, "color": 0xFFFFFF, "intensity": float(intensity),
                       "matrix": _column_major(_translation(*position))}}


def _node_name(label: str) -> str:
    """A scene-tree path component for a panel label ("ground truth" -> "ground_truth")."""
    name = re.sub(r"[^A-Za-z0-9_-]+", "_", label).strip("_")
    if not name:
        raise ValueError(f"panel label {label!r} has no letters or digits")
    return name


class OccupancyScene:
    """Builds the meshcat commands of one or more occupancy panels.

    grid    the GridConfig of every panel (range_min, voxel_size, shape)
    margin  gap in metres between side-by-side panels
    dt      seconds between frames of a sequence (0.5 s = the 2 Hz keyframes)
    history number of observed frames (the current one included); None = all frames
            are shown with t = k * dt
    fill    cube edge as a fraction of the voxel size (1 = touching cubes)
    """

    def __init__(self, grid: GridConfig, margin: float = 8.0, dt: float = 0.5,
                 history: int | None = None, palette: np.ndarray = OCC3D_PALETTE,
                 fill: float = 1.0, show_captions: bool = True):
        if not isinstance(grid, GridConfig):
            raise TypeError(f"grid: expected a GridConfig, got {type(grid).__name__}")
        if not (dt > 0 and margin >= 0):
            raise ValueError(f"need dt > 0 and margin >= 0, got dt={dt}, margin={margin}")
        self.grid, self.margin, self.dt, self.history = grid, float(margin), float(dt), history
        self.palette, self.fill, self.show_captions = palette, fill, show_captions
        self.panels: list = []       # (label, node name, frames (T, X, Y, Z), masks or None)
        self.cameras: list = []      # (16, 3) point arrays in the ego frame

    # -- content -------------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return max((p[2].shape[0] for p in self.panels), default=0)

    def add_panel(self, label: str, frames: np.ndarray, masks: np.ndarray | None = None) -> None:
        """Add a panel: frames (X, Y, Z) or (T, X, Y, Z) uint8 class ids (17 = free).

        masks (same shape, or one (X, Y, Z) mask for every frame) hide unobserved voxels.
        Every panel with T > 1 must have the same T; a one-frame panel stays on screen.
        """
        frames = np.asarray(frames)
        if frames.ndim == 3:
            frames = frames[None]
        if frames.ndim != 4:
            raise ValueError(f"panel {label!r}: expected (X, Y, Z) or (T, X, Y, Z), got {frames.shape}")
        for t in range(frames.shape[0]):
            check_occupancy(f"panel {label!r} frame {t}", frames[t], self.grid)
        if masks is not None:
            masks = np.asarray(masks)
            if masks.shape == frames.shape[1:]:          # one mask for every frame
                masks = np.broadcast_to(masks, frames.shape)
            masks = check_mask(f"panel {label!r} masks", masks, frames.shape)
        t_new, t_old = frames.shape[0], self.num_frames
        if t_new > 1 and t_old > 1 and t_new != t_old:
            raise ValueError(f"panel {label!r} has {t_new} frames but earlier panels have {t_old}")
        name = _node_name(label)
        if any(p[1] == name for p in self.panels):
            raise ValueError(f"a panel named {label!r} already exists")
        self.panels.append((label, name, frames, masks))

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

    def default_camera_position(self) -> np.ndarray:
        """Behind and above the row of panels, far enough to see all of them (world frame)."""
        length = self.grid.range_max[0] - self.grid.range_min[0]
        width = (self.grid.range_max[1] - self.grid.range_min[1]) * max(1, len(self.panels)) \
            + self.margin * max(0, len(self.panels) - 1)
        reach = max(length, 0.8 * width)
        xc = (self.grid.range_min[0] + self.grid.range_max[0]) / 2
        return np.array([xc - 0.7 * reach, 0.0, 0.6 * reach])

    # -- the commands ----------------------------------------------------------------------
    def _frame_caption(self, label: str, k: int, t_frames: int) -> str:
        if t_frames == 1:
            return label
        if self.history is None:
            return f"{label}  frame {k}"
        t = self.frame_time(k)
        return f"{label}  {'forecast' if t > 0 else 'history'} t={t:+.1f}s"

    def _caption_matrix(self) -> np.ndarray:
        """Pose of a caption: flat on the ground, just behind the grid, readable from behind.

        The text square's local x (text right) goes to ego -y and local y (text up) to ego +x.
        """
        g = self.grid
        size = self._caption_size()
        m = np.array([[0.0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        m[:3, 3] = (g.range_min[0] - 0.12 * size, (g.range_min[1] + g.range_max[1]) / 2,
                    g.range_min[2] - 0.05)
        return m

    def _caption_size(self) -> float:
        return 0.5 * (self.grid.range_max[1] - self.grid.range_min[1])

    def commands(self, camera_position=None) -> list:
        """The full list of meshcat command dicts (viewer setup first, animation last)."""
        if not self.panels:
            raise ValueError("OccupancyScene: add at least one panel before building commands")
        g = self.grid
        cmds = [
            # A neutral grey background: the default sky blue has the hue of the "car" colour.
            mc.set_property("/Background", "top_color", [0.96, 0.96, 0.96]),
            mc.set_property("/Background", "bottom_color", [0.80, 0.80, 0.82]),
            mc.set_property("/Grid", "visible", False),      # a 20 m helper grid at z = 0
            mc.set_property("/Axes", "visible", False),
            # meshcat's default lights sit within 10 m of the origin; add a sun for 80 m grids.
            mc.set_object("/Lights/Sun", _directional_light("sun", (-30.0, 20.0, 100.0), 0.55)),
        ]
        pos = self.default_camera_position() if camera_position is None \
            else np.asarray(camera_position, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise ValueError(f"camera_position: expected 3 finite numbers, got {pos!r}")
        # The camera node is rotated +90 deg about x (three.js is y-up): world (x, y, z) is
        # (x, z, -y) in its local frame.
        cmds.append(mc.set_property(CAMERA_PATH, "position", [float(pos[0]), float(pos[2]),
                                                              float(-pos[1])]))
        cmds.append(mc.set_property(CAMERA_PATH, "far", float(20 * np.linalg.norm(pos) + 100)))

        t_frames = self.num_frames
        hidden, clips = [], []
        for (label, name, frames, masks), y in zip(self.panels, self.panel_offsets()):
            panel = f"{ROOT}/{name}"
            cmds.append(mc.set_transform(panel, _translation(0.0, float(y), 0.0)))
            for k in range(frames.shape[0]):
                node = f"{panel}/frame_{k:03d}" if frames.shape[0] > 1 else f"{panel}/static"
                mask = None if masks is None else masks[k]
                cmds.append(mc.set_object(f"{node}/voxels", occupancy_object(
                    frames[k], g, mask, self.palette, name=f"{name}/{k}/voxels", fill=self.fill)))
                if self.show_captions:
                    cmds.append(mc.set_object(f"{node}/caption", _text_object(
                        self._frame_caption(label, k, frames.shape[0]), self._caption_size(),
                        self._caption_matrix(), name=f"{name}/{k}/caption")))
                if frames.shape[0] > 1:
                    if k > 0:
                        hidden.append(mc.set_property(node, "visible", False))
                    clips.append({"path": node, "clip": self._visibility_clip(k, t_frames)})
            cmds.append(mc.set_object(f"{panel}/ego", ego_box_object(name=f"{name}/ego")))
            for n, pts in enumerate(self.cameras):
                cmds.append(mc.set_object(f"{panel}/cameras/cam_{n}",
                                          _line_segments_object(pts, name=f"{name}/cam_{n}")))
        cmds += hidden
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
