"""The training-side view of a data set folder (synthetic or converted real data).

    ds = TinyDataset("tiny_data/generated/tiny", get_preset("tiny"), split="train")
    s = ds[0]
    s.images      (V, H, W, 3) uint8, resized to preset.images.hw if stored otherwise
    s.K           (V, 3, 3) intrinsics at that size
    s.cam_to_ego  (V, 4, 4) camera -> ego frame of the LIDAR_TOP keyframe
    s.ego_to_global (4, 4)  that ego frame -> global
    s.depth2d     (V, H, W) float32, 0 = no label       (labels2d, LiDAR z-buffer)
    s.sem2d       (V, H, W) uint8, 255 = no label
    s.occ, s.mask_camera, s.mask_lidar  (X, Y, Z) uint8 at the preset grid

The reference frame of a sample is the ego frame at the LIDAR_TOP keyframe, because
Occ3D's labels live there (DESIGN.md §4). In real nuScenes the cameras fire a few
milliseconds off the LiDAR, so ``cam_to_ego`` folds the small ego motion in:
inv(E_lidar) E_cam C_cam. For synthetic data it is just the calibrated_sensor.

2D labels: ``labels2d="auto"`` reads ``labels2d/<H>x<W>/`` if it is there and otherwise
projects the LiDAR on the fly; ``"cache"`` insists on the files; ``"compute"`` always
projects. Occupancy comes from Occ3D ``gts`` down-sampled with ``labels_at_preset``.
"""

from __future__ import annotations

import glob
import json
import os
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import Preset
from .labels2d import labels_for_sample, labels2d_path, load_labels2d, scale_intrinsics
from .nuscenes_tables import NuScenesDB
from .occ3d import labels_at_preset, read_annotations, read_labels_npz
from .recording import CAMERA_NAMES
from .splits import check_split_name, split_scenes
from .transforms import compose, invert_transform
from .writers import MANIFEST_NAME

__all__ = ["TinySample", "TinyDataset", "detect_version", "read_image"]


@dataclass
class TinySample:
    scene_name: str
    sample_token: str
    timestamp_us: int
    images: np.ndarray        # (V, H, W, 3) uint8 RGB
    K: np.ndarray             # (V, 3, 3)
    cam_to_ego: np.ndarray    # (V, 4, 4)
    ego_to_global: np.ndarray  # (4, 4)
    depth2d: np.ndarray       # (V, H, W) float32
    sem2d: np.ndarray         # (V, H, W) uint8
    occ: np.ndarray           # (X, Y, Z) uint8
    mask_camera: np.ndarray   # (X, Y, Z) uint8
    mask_lidar: np.ndarray    # (X, Y, Z) uint8


def detect_version(root) -> str:
    """The table version of a data set: from the manifest, else the single v1.0-* folder."""
    root = os.fspath(root)
    man = os.path.join(root, MANIFEST_NAME)
    if os.path.isfile(man):
        with open(man) as f:
            return json.load(f)["version"]
    found = sorted(os.path.basename(p) for p in glob.glob(os.path.join(root, "v1.0-*"))
                   if os.path.isdir(p))
    if len(found) != 1:
        raise ValueError(f"{root}: expected exactly one v1.0-* table folder, found {found}")
    return found[0]


def read_image(path: str, expected_hw: tuple | None = None) -> np.ndarray:
    """Decode an image file to (H, W, 3) uint8 RGB; check its size against the table."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"image not found: {path}")
    data = np.fromfile(path, dtype=np.uint8)
    # libjpeg decodes a truncated file as far as it goes and only warns on stderr: a JPEG
    # must end with its End-Of-Image marker (FF D9), a PNG with its IEND chunk.
    if path.lower().endswith((".jpg", ".jpeg")) and (data.size < 4 or data[-2] != 0xFF or data[-1] != 0xD9):
        raise ValueError(f"{path}: truncated JPEG (no end-of-image marker)")
    if path.lower().endswith(".png") and bytes(data[-8:-4]) != b"IEND":
        raise ValueError(f"{path}: truncated PNG (no IEND chunk)")
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise ValueError(f"{path}: OpenCV cannot decode this image")
    if expected_hw is not None and bgr.shape[:2] != tuple(expected_hw):
        raise ValueError(f"{path}: image is {bgr.shape[0]}x{bgr.shape[1]} (HxW) but sample_data "
                         f"says {expected_hw[0]}x{expected_hw[1]}")
    return np.ascontiguousarray(bgr[..., ::-1])


class TinyDataset:
    """Samples of one split ("train", "val", "test" or "all"), scene by scene in time order."""

    def __init__(self, root, preset: Preset, split: str = "train", labels2d: str = "auto",
                 version: str | None = None):
        check_split_name(split)
        if labels2d not in ("auto", "cache", "compute"):
            raise ValueError(f"labels2d must be 'auto', 'cache' or 'compute', got {labels2d!r}")
        if preset.num_cameras != len(CAMERA_NAMES):
            raise ValueError(f"preset '{preset.name}' asks for {preset.num_cameras} cameras; "
                             f"nuScenes data has {len(CAMERA_NAMES)}")
        self.root = os.fspath(root)
        self.preset = preset
        self.hw = tuple(preset.images.hw)
        self.labels2d_mode = labels2d
        self.version = version or detect_version(self.root)
        self.db = NuScenesDB(self.root, self.version)
        self.annotations = read_annotations(os.path.join(self.root, "annotations.json"))
        names = split_scenes(self.annotations, split, os.path.join(self.root, "annotations.json"))
        self.split = split
        self.scene_names = list(names)
        self.index = []   # (scene name, position in scene, Sample record)
        self.scene_ranges = {}
        infos = self.annotations["scene_infos"]
        for name in self.scene_names:
            scene = self.db.scene_by_name(name)
            start = len(self.index)
            for pos, s in enumerate(self.db.scene_samples(scene.token)):
                if s.token not in infos.get(name, {}):
                    raise ValueError(f"{self.root}/annotations.json: sample {s.token!r} of scene "
                                     f"{name!r} has no Occ3D entry")
                self.index.append((name, pos, s))
            self.scene_ranges[name] = (start, len(self.index))

    def __len__(self) -> int:
        return len(self.index)

    # ------------------------------------------------------------------ parts
    def lidar_sample_data(self, i: int):
        return self.db.sample_data_for(self.index[i][2].token, "LIDAR_TOP")

    def ego_to_global(self, i: int) -> np.ndarray:
        """(4, 4) ego->global at the LIDAR_TOP keyframe of sample ``i``."""
        return self.db.ego_to_global(self.lidar_sample_data(i))

    def cameras(self, i: int):
        """(images (V,H,W,3) uint8, K (V,3,3), cam_to_ego (V,4,4)) at the preset size."""
        token = self.index[i][2].token
        lidar_e2g_inv = invert_transform(self.ego_to_global(i))
        imgs, Ks, c2e = [], [], []
        for ch in CAMERA_NAMES:
            sd = self.db.sample_data_for(token, ch)
            img = read_image(self.db.path(sd), (sd.height, sd.width))
            K = self.db.camera_intrinsic(sd)
            if img.shape[:2] != self.hw:
                shrink = img.shape[0] >= self.hw[0] and img.shape[1] >= self.hw[1]
                interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR  # area-average to shrink
                K = scale_intrinsics(K, img.shape[:2], self.hw)
                img = cv2.resize(img, (self.hw[1], self.hw[0]), interpolation=interp)
            imgs.append(img)
            Ks.append(K)
            c2e.append(compose(lidar_e2g_inv, self.db.ego_to_global(sd), self.db.sensor_to_ego(sd)))
        return np.stack(imgs), np.stack(Ks), np.stack(c2e)

    def calibration(self, i: int):
        """(K (V,3,3), cam_to_ego (V,4,4)) of sample ``i``, as :meth:`cameras` gives them,
        without reading the images (the stored size is the table's, which ``read_image``
        checks against the files)."""
        token = self.index[i][2].token
        lidar_e2g_inv = invert_transform(self.ego_to_global(i))
        Ks, c2e = [], []
        for ch in CAMERA_NAMES:
            sd = self.db.sample_data_for(token, ch)
            K = self.db.camera_intrinsic(sd)
            if (sd.height, sd.width) != self.hw:
                K = scale_intrinsics(K, (sd.height, sd.width), self.hw)
            Ks.append(K)
            c2e.append(compose(lidar_e2g_inv, self.db.ego_to_global(sd), self.db.sensor_to_ego(sd)))
        return np.stack(Ks), np.stack(c2e)

    def labels2d(self, i: int):
        """(depth (V,H,W) float32, semantics (V,H,W) uint8) at the preset image size."""
        token = self.index[i][2].token
        cached = os.path.isfile(labels2d_path(self.root, self.hw, token))
        if self.labels2d_mode == "cache" or (self.labels2d_mode == "auto" and cached):
            lab = load_labels2d(self.root, self.hw, token, len(CAMERA_NAMES))
        else:
            lab = labels_for_sample(self.db, token, self.hw)
        return lab.depth, lab.semantics

    def occupancy(self, i: int):
        """Occ3D labels of sample ``i`` at the preset grid (Occ3DLabels)."""
        name, _, s = self.index[i]
        info = self.annotations["scene_infos"][name][s.token]
        return labels_at_preset(read_labels_npz(os.path.join(self.root, info["gt_path"])),
                                self.preset)

    def __getitem__(self, i: int) -> TinySample:
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample index {i} out of range for {len(self)} samples")
        i %= len(self)
        name, _, s = self.index[i]
        images, K, c2e = self.cameras(i)
        depth, sem = self.labels2d(i)
        occ = self.occupancy(i)
        return TinySample(scene_name=name, sample_token=s.token, timestamp_us=int(s.timestamp),
                          images=images, K=K, cam_to_ego=c2e, ego_to_global=self.ego_to_global(i),
                          depth2d=depth, sem2d=sem, occ=occ.semantics,
                          mask_camera=occ.mask_camera, mask_lidar=occ.mask_lidar)
