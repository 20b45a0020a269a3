"""The paper's own numbers, to print beside ours (Tables 1, 2, 3, 4 and 6 of RenderWorld).

Values are copied from the paper's tables (``renderworld.tex``), in % except L2 (metres).
They are facts about a different experiment, so every table that shows them also shows
``WHY_DIFFERENT``: the paper trains on real nuScenes with a pretrained backbone on a GPU;
rwref trains on a synthetic town with a small from-scratch network for a few hundred
CPU steps. Only the ordering against the baselines (Copy&Paste, constant velocity) and
between ablation rows is comparable, not the size of the numbers.

Each row uses the dict layout of the matching ``rwref.eval.tables`` function, with
fractions (0.2787 for 27.87 %) as our own rows are, so one formatter prints both. The
formatters recompute the "Avg." columns from the three horizons, so an average can differ
from the paper's printed one by 0.01 (Copy&Paste's mIoU: 11.32 against the printed 11.33);
tests/eval/test_paper_tables.py checks every printed average within that rounding.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PAPER", "WHY_DIFFERENT", "paper_occupancy_rows", "paper_forecasting_rows",
           "paper_planning_rows", "paper_ablation_rows", "paper_settings_rows"]

PAPER = "paper, nuScenes val"

WHY_DIFFERENT = (
    "Why the paper's rows differ: they come from real nuScenes (700 training scenes, "
    "150 val scenes, real cameras and LiDAR), the 200x200x16 Occ3D grid, a pretrained "
    "BEVStereo4D/Swin image backbone and GPU-length training. rwref's rows come from the "
    "synthetic town (12 scenes at the tiny preset: 8 train, 2 val, 2 test; a coarser grid than 200x200x16 for "
    "the tokenizer and world model below the paper preset), a small CNN trained from scratch and a few hundred "
    "steps per stage on 2 CPU cores. The metrics follow the same conventions; compare "
    "orderings (against "
    "Copy&Paste, constant velocity, the ablation rows), not magnitudes.")


def _pct(values) -> np.ndarray:
    return np.array([np.nan if v is None else v / 100.0 for v in values])


# Table 1, classes 0..16 in Occ3D order (others, barrier, ..., vegetation), 2D supervision.
_TABLE1 = {
    "RenderWorld": (27.87, [6.83, 32.54, 7.44, 21.15, 29.92, 16.68, 11.43, 17.45, 16.48, 24.02,
                            27.86, 75.05, 36.82, 50.12, 53.04, 22.75, 24.23]),
    "RenderOcc": (23.93, [5.69, 27.56, 14.36, 19.91, 20.56, 11.96, 12.42, 12.14, 14.34, 20.81,
                          18.94, 68.85, 33.35, 42.01, 43.94, 17.36, 22.61]),
}


def paper_occupancy_rows() -> list[dict]:
    """Table 1's 2D-supervised rows of RenderWorld and RenderOcc (occupancy_table layout)."""
    rows = []
    for name, (miou, ious) in _TABLE1.items():
        rows.append({"method": f"{name} ({PAPER})", "gt": "2D", "miou": miou / 100.0,
                     "ious": np.append(_pct(ious), np.nan)})
    return rows


# Table 2 (OccWorld convention): mIoU 1/2/3 s, IoU 1/2/3 s.
_TABLE2 = [
    ("Copy&Paste", "3D-Occ", [14.91, 10.54, 8.52], [24.47, 19.77, 17.31]),
    ("OccWorld", "3D-Occ", [25.78, 15.14, 10.51], [34.63, 25.07, 20.18]),
    ("RenderWorld", "3D-Occ", [28.69, 18.89, 14.83], [37.74, 28.41, 24.08]),
    ("RenderWorld", "Camera", [2.83, 2.55, 2.37], [14.61, 13.61, 12.98]),
]


def paper_forecasting_rows() -> list[dict]:
    """Table 2's rows (forecasting_table layout), OccWorld convention, no aux. supervision."""
    return [{"method": f"{name} ({PAPER})", "input": inp, "aux": "None",
             "miou": dict(zip((1, 2, 3), _pct(m))), "iou": dict(zip((1, 2, 3), _pct(i)))}
            for name, inp, m, i in _TABLE2]


# Table 3 (single-step at t): L2 (m) 1/2/3 s, collision (%) 1/2/3 s.
_TABLE3 = [
    ("OccWorld", "3D-Occ", [0.43, 1.08, 1.99], [0.07, 0.38, 1.35]),
    ("RenderWorld", "3D-Occ", [0.35, 0.91, 1.84], [0.05, 0.40, 1.39]),
    ("OccWorld-S", "Camera", [0.67, 1.69, 3.13], [0.19, 1.28, 4.59]),
    ("RenderWorld", "Camera", [0.48, 1.30, 2.67], [0.14, 0.55, 2.23]),
]


def paper_planning_rows() -> list[dict]:
    """Table 3's OccWorld and RenderWorld rows (planning_table layout: L2 m, collision fraction)."""
    return [{"method": f"{name} ({PAPER})", "input": inp, "aux": "None",
             "l2": dict(zip((1, 2, 3), l2)), "collision": dict(zip((1, 2, 3), _pct(co)))}
            for name, inp, l2, co in _TABLE3]


# Table 6: (air mask, separate VAE) -> reconstruction mIoU.
_TABLE6 = [(False, False, 35.13), (True, False, 37.68), (False, True, 35.42), (True, True, 40.25)]


def paper_ablation_rows() -> list[dict]:
    """Table 6's four rows (ablation_table layout)."""
    return [{"air_mask": a, "separate": s, "miou": m / 100.0, "method": PAPER}
            for a, s, m in _TABLE6]


# Table 4: (latent side, channels, K) -> forecasting mIoU 1/2/3 s, planning L2 1/2/3 s.
_TABLE4 = [
    ((50, 128, 512), [28.69, 18.89, 14.83], [0.35, 0.91, 1.84]),
    ((50, 128, 256), [27.16, 18.09, 14.45], [0.35, 0.87, 1.81]),
    ((50, 128, 1024), [26.34, 18.37, 14.97], [0.39, 1.05, 2.16]),
    ((25, 256, 512), [15.15, 12.01, 9.56], [3.21, 5.98, 8.92]),
    ((100, 128, 512), [21.68, 15.07, 11.67], [0.45, 1.29, 2.28]),
]


def paper_settings_rows() -> list[dict]:
    """Table 4's five tokenizer settings with the paper's forecasting mIoU and planning L2."""
    return [{"latent": side, "channels": ch, "codebook": k,
             "miou": dict(zip((1, 2, 3), _pct(m))), "l2": dict(zip((1, 2, 3), l2))}
            for (side, ch, k), m, l2 in _TABLE4]
