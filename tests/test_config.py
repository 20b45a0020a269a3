import numpy as np
import pytest

from rwref.config import (IMG2OCC_ENCODER_SCHEDULE, IMG2OCC_SCHEDULE, OCC3D_GRID, PRESETS,
                          VAE_SCHEDULE, WORLD_SCHEDULE, ScheduleConfig, cosine_schedule,
                          get_preset)
from rwref.nn.optim import CosineSchedule


def test_occ3d_geometry():
    assert OCC3D_GRID.shape == (200, 200, 16)
    assert OCC3D_GRID.num_voxels == 640_000


@pytest.mark.parametrize("name,shape,factor", [("smoke", (50, 50, 4), 4), ("tiny", (100, 100, 8), 2),
                                               ("paper", (200, 200, 16), 1)])
def test_presets(name, shape, factor):
    p = get_preset(name)
    assert p.grid.shape == shape and p.grid.factor_from_occ3d == factor
    lat = p.grid.shape[0] // p.vae.downsample
    assert lat * p.vae.downsample == p.grid.shape[0]


@pytest.mark.parametrize("name,batch", [("smoke", 2), ("tiny", 2), ("paper", 1)])
def test_each_stage_batch_is_a_preset_setting(name, batch):
    # the tokenizer and the world model read their default batch from the preset, nowhere else
    p = get_preset(name)
    assert (p.vae.batch, p.world.batch) == (batch, batch)


def test_unknown_preset():
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        get_preset("huge")


# --- learning-rate schedules: one function, each stage's setting --------------------------
# Each stage's schedule spelled out in CosineSchedule's own arguments, for a run of `total`
# steps at `peak`: (the stage's setting in config.py, that schedule). They must agree exactly.
INLINE = {
    "img2occ": (IMG2OCC_SCHEDULE, lambda peak, total: CosineSchedule(
        peak, total, warmup_steps=min(10, total - 1), warmup_start_lr=peak * 0.1,
        min_lr=peak * 0.05)),
    "img2occ encoder": (IMG2OCC_ENCODER_SCHEDULE, lambda peak, total: CosineSchedule(
        peak, total, warmup_steps=min(20, total - 1), warmup_start_lr=peak * 0.1,
        min_lr=peak * 0.05)),
    "vae": (VAE_SCHEDULE, lambda peak, total: CosineSchedule(
        peak, total, warmup_steps=min(20, total // 10), min_lr=peak / 10)),
    "world": (WORLD_SCHEDULE, lambda peak, total: CosineSchedule(
        peak, total, warmup_steps=min(max(1, total // 20), total - 1), warmup_start_lr=peak * 0.1,
        min_lr=peak * 0.05)),
}
PEAKS = {"img2occ": "img2occ", "img2occ encoder": "img2occ", "vae": "vae", "world": "world"}
TOTALS = (1, 2, 3, 9, 10, 11, 19, 20, 21, 39, 40, 41, 199, 200, 201, 300, 400, 800, 1200, 2000)


@pytest.mark.parametrize("stage", sorted(INLINE))
def test_each_stage_keeps_its_schedule_bit_for_bit(stage):
    """Every step's learning rate equals the spelled-out schedule's exactly, at every
    preset's default peak (the default runs) and for runs of many lengths."""
    setting, inline = INLINE[stage]
    for peak in sorted({getattr(p, PEAKS[stage]).lr for p in PRESETS.values()}):
        for total in TOTALS + tuple(getattr(p, PEAKS[stage]).steps for p in PRESETS.values()):
            new, old = cosine_schedule(peak, total, setting), inline(peak, total)
            assert new.warmup_steps == old.warmup_steps, (stage, total)
            assert [new.lr_at(s) for s in range(total + 2)] == \
                   [old.lr_at(s) for s in range(total + 2)], (stage, peak, total)


def test_warmup_fraction_is_the_integer_division_for_every_length():
    """floor(0.05 n) == n // 20 and floor(0.1 n) == n // 10 for every run length up to 10^6
    (the fractions' float error never crosses an integer)."""
    n = np.arange(1, 1_000_001)
    assert np.array_equal(np.floor(WORLD_SCHEDULE.warmup_fraction * n), n // 20)
    assert np.array_equal(np.floor(VAE_SCHEDULE.warmup_fraction * n), n // 10)
    for total in (1, 2, 20, 21, 999_999, 1_000_000):
        assert WORLD_SCHEDULE.warmup_steps(total) == min(max(1, total // 20), total - 1)
        assert VAE_SCHEDULE.warmup_steps(total) == min(20, total // 10)


def test_schedule_shape_and_override():
    s = cosine_schedule(1.0, 100, ScheduleConfig(warmup_fraction=0.1, warmup_min=0,
                                                 start_ratio=0.5, final_ratio=0.25))
    assert (s.warmup_steps, s.lr_at(0), s.lr_at(10), s.lr_at(100)) == (10, 0.5, 1.0, 0.25)
    assert cosine_schedule(1.0, 100, IMG2OCC_SCHEDULE, warmup_steps=3).warmup_steps == 3
    assert cosine_schedule(1.0, 2, IMG2OCC_SCHEDULE, warmup_steps=3).warmup_steps == 1
