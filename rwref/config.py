"""Size presets (DESIGN.md §7): one module, one frozen dataclass per concern.

    from rwref.config import get_preset
    cfg = get_preset("tiny")
    cfg.grid.shape      # (100, 100, 8)
    cfg.images.hw       # (96, 176)

``smoke`` is for tests and CI (whole pipeline < 2 min), ``tiny`` for the README
and notebooks (<= 20 min), ``paper`` has the paper's sizes (runs; slow).
Each component owns its own section (``vae``, ``world``, ``img2occ``); shared
geometry (grid, images, rig) lives in ``grid`` and ``images``.

The learning-rate schedules of the stages are the same at every preset: one
``ScheduleConfig`` per stage below (``IMG2OCC_SCHEDULE`` ...), turned into a schedule by
``cosine_schedule``, the one every training loop uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from .nn.optim import CosineSchedule

__all__ = ["GridConfig", "ImageConfig", "DataConfig", "Img2OccConfig", "VAEConfig",
           "WorldConfig", "Preset", "PRESETS", "get_preset", "OCC3D_GRID", "ScheduleConfig",
           "WARMUP_FRACTION", "WARMUP_START_RATIO", "FINAL_LR_RATIO", "IMG2OCC_SCHEDULE",
           "IMG2OCC_ENCODER_SCHEDULE", "VAE_SCHEDULE", "WORLD_SCHEDULE", "cosine_schedule"]


@dataclass(frozen=True)
class GridConfig:
    """An Occ3D-style ego-frame voxel grid, indexed [x, y, z] (x fwd, y left, z up).

    Voxel centre i along an axis is ``range_min + (i + 0.5) * voxel_size``.
    """
    range_min: tuple = (-40.0, -40.0, -1.0)
    range_max: tuple = (40.0, 40.0, 5.4)
    voxel_size: float = 0.4

    @property
    def shape(self) -> tuple:
        return tuple(int(round((hi - lo) / self.voxel_size))
                     for lo, hi in zip(self.range_min, self.range_max))

    @property
    def num_voxels(self) -> int:
        x, y, z = self.shape
        return x * y * z

    @property
    def factor_from_occ3d(self) -> int:
        """Down-sampling factor from the 0.4 m Occ3D grid (majority pooling)."""
        return int(round(self.voxel_size / 0.4))


OCC3D_GRID = GridConfig()  # 200 x 200 x 16 at 0.4 m: 640,000 voxels


@dataclass(frozen=True)
class ImageConfig:
    """Camera image size; intrinsics are nuScenes' scaled to this size."""
    height: int = 96
    width: int = 176

    @property
    def hw(self) -> tuple:
        return (self.height, self.width)


@dataclass(frozen=True)
class DataConfig:
    """The synthetic world and the sequence windows."""
    num_scenes: int = 12      # 8 train, 2 val, 2 test
    keyframes_per_scene: int = 40
    val_scenes: int = 2       # settings are chosen here
    test_scenes: int = 2      # held out: the tables are reported here (rwref/data/splits.py)
    history: int = 5          # frames of history, the current one included (2 s at 2 Hz)
    future: int = 6           # frames to forecast (3 s at 2 Hz)
    lidar_beams: int = 32
    lidar_azimuth_steps: int = 1024


@dataclass(frozen=True)
class Img2OccConfig:
    feat_channels: int = 16   # image-encoder output channels
    vox_channels: int = 16    # 3D head channels
    mlp_hidden: int = 16      # anchor -> Gaussian attribute MLP
    steps: int = 300
    lr: float = 3e-3
    batch_samples: int = 1
    encoder_steps: int = 1200  # the 2D warm-up of the image encoder (img2occ/pretrain.py)
    # multi-frame 2D labels (img2occ/multiframe.py): Eq. 6-7 also on the cameras of the
    # keyframes t-K .. t+K. K = 2 by measurement (docs/results.md, Table 1 one extra at a time)
    multi_frame: int = 2


@dataclass(frozen=True)
class VAEConfig:
    embed_dim: int = 8        # class-embedding channels per height slice
    channels: tuple = (32, 64)  # encoder widths per resolution level
    downsample: int = 4       # occupancy grid -> latent grid factor
    code_dim: int = 16        # D, per codebook group
    codebook_size: int = 128  # K
    groups: int = 2           # G code indices per latent cell
    beta: float = 1.0         # commitment weight (Eq. 16)
    lambda_lovasz: float = 1.0  # lambda1 (Eq. 19)
    steps: int = 400
    lr: float = 1e-3
    batch: int = 2            # occupancy samples per step


@dataclass(frozen=True)
class WorldConfig:
    dim: int = 64             # token channels at scale 0
    heads: int = 4
    blocks_per_scale: int = 2
    num_scales: int = 2       # K + 1
    lambda_ego: float = 1.0   # lambda2 (Eq. 20)
    # tiny: 800 steps. At 400 the forecast was below Copy&Paste at 1 s and
    # 2 s in the Occ3D convention; 800 (val token accuracy 0.659 -> 0.695) beats it at
    # 1, 2 and 3 s, and the faster attention kernel pays for most of the extra time.
    steps: int = 800
    lr: float = 1e-3
    batch: int = 2            # token windows per step


@dataclass(frozen=True)
class Preset:
    name: str
    grid: GridConfig
    images: ImageConfig
    data: DataConfig = field(default_factory=DataConfig)
    img2occ: Img2OccConfig = field(default_factory=Img2OccConfig)
    vae: VAEConfig = field(default_factory=VAEConfig)
    world: WorldConfig = field(default_factory=WorldConfig)
    num_cameras: int = 6


PRESETS: dict[str, Preset] = {
    "smoke": Preset(
        name="smoke",
        grid=GridConfig(voxel_size=1.6),            # 50 x 50 x 4
        images=ImageConfig(height=36, width=64),
        data=DataConfig(num_scenes=2, keyframes_per_scene=14, val_scenes=1, test_scenes=0,
                        lidar_beams=16, lidar_azimuth_steps=256),
        img2occ=Img2OccConfig(feat_channels=8, vox_channels=8, mlp_hidden=8, steps=20,
                              encoder_steps=10, multi_frame=0),  # smoke: the current frame only
        vae=VAEConfig(embed_dim=4, channels=(16, 16), downsample=2, code_dim=8,
                      codebook_size=32, steps=20),
        world=WorldConfig(dim=16, heads=2, blocks_per_scale=1, num_scales=2, steps=20),
    ),
    "tiny": Preset(
        name="tiny",
        grid=GridConfig(voxel_size=0.8),            # 100 x 100 x 8
        images=ImageConfig(height=96, width=176),
        # 32 encoder channels: with the 2D warm-up, val mIoU 8.36 against
        # 7.46 for 16 after 300 end-to-end steps, for ~5 % more time per step
        img2occ=Img2OccConfig(feat_channels=32),
    ),
    "paper": Preset(
        name="paper",
        grid=GridConfig(voxel_size=0.4),            # 200 x 200 x 16
        images=ImageConfig(height=256, width=704),
        vae=VAEConfig(embed_dim=8, channels=(64, 128), downsample=4, code_dim=64,
                      codebook_size=512, steps=2000, batch=1),
        world=WorldConfig(dim=128, heads=8, blocks_per_scale=2, num_scales=3, steps=2000,
                          batch=1),
    ),
}


def get_preset(name: str, **overrides) -> Preset:
    """Return the named preset; ``overrides`` replace top-level fields."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    preset = PRESETS[name]
    return replace(preset, **overrides) if overrides else preset


# ---------------------------------------------------------------- learning-rate schedules
WARMUP_FRACTION = 0.05     # warm-up steps as a fraction of the run
WARMUP_START_RATIO = 0.1   # learning rate at step 0, as a fraction of the peak
FINAL_LR_RATIO = 0.05      # learning rate at the last step, as a fraction of the peak


@dataclass(frozen=True)
class ScheduleConfig:
    """A stage's learning-rate schedule, relative to its peak lr and length, so one setting
    serves every preset: a linear warm-up from ``start_ratio`` * peak to the peak, then a
    half cosine down to ``final_ratio`` * peak at the last step
    (``rwref.nn.optim.CosineSchedule``), with

        warm-up steps = clip(floor(warmup_fraction * total), warmup_min, warmup_max),
                        and at most total - 1 (the schedule needs one step after it)

    A fixed warm-up of n steps is ``warmup_fraction=0, warmup_min=n``.
    """
    warmup_fraction: float = WARMUP_FRACTION
    warmup_min: int = 1
    warmup_max: int | None = None
    start_ratio: float = WARMUP_START_RATIO
    final_ratio: float = FINAL_LR_RATIO

    def warmup_steps(self, total_steps: int) -> int:
        n = max(math.floor(self.warmup_fraction * total_steps), self.warmup_min)
        if self.warmup_max is not None:
            n = min(n, self.warmup_max)
        return min(n, total_steps - 1)


# Per stage. Img2Occ: 10 steps (TrainOptions.warmup sets it per run); its image encoder's
# 2D warm-up (img2occ/pretrain.py): 20 steps. The tokenizer: 10 % of the run, at most 20
# steps, from 0, down to 0.1 of the peak. The world model: the defaults.
IMG2OCC_SCHEDULE = ScheduleConfig(warmup_fraction=0.0, warmup_min=10)
IMG2OCC_ENCODER_SCHEDULE = ScheduleConfig(warmup_fraction=0.0, warmup_min=20)
VAE_SCHEDULE = ScheduleConfig(warmup_fraction=0.1, warmup_min=0, warmup_max=20, start_ratio=0.0,
                              final_ratio=0.1)
WORLD_SCHEDULE = ScheduleConfig()


def cosine_schedule(peak_lr: float, total_steps: int, schedule: ScheduleConfig,
                    warmup_steps: int | None = None) -> CosineSchedule:
    """The learning rate of every step of a run of ``total_steps`` (``.lr_at(step)``).
    ``warmup_steps`` replaces the schedule's warm-up length (still at most total - 1)."""
    warmup = (schedule.warmup_steps(total_steps) if warmup_steps is None
              else min(warmup_steps, total_steps - 1))
    return CosineSchedule(peak_lr, total_steps, warmup_steps=warmup,
                          warmup_start_lr=peak_lr * schedule.start_ratio,
                          min_lr=peak_lr * schedule.final_ratio)
