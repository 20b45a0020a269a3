"""Markdown tables in the layout of the paper's Tables 1, 2, 3 and 6."""

from __future__ import annotations

import numpy as np

from ..data.classes import OCC3D_CLASSES

__all__ = ["occupancy_table", "forecasting_table", "planning_table", "ablation_table",
           "settings_table", "fmt"]

_SHORT = ["Others", "barrier", "bicycle", "bus", "car", "cons. veh", "motorcycle", "pedestrian",
          "traffic cone", "trailer", "truck", "dri. sur", "other flat", "sidewalk", "terrain",
          "manmade", "vegetation"]


def fmt(value: float, scale: float = 100.0) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value * scale:.2f}"


def _horizons(values: dict, scale: float = 100.0) -> str:
    """The 1 s, 2 s, 3 s cells of a row and their average: "a | b | c | avg"."""
    v = [values[s] for s in (1, 2, 3)]
    return " | ".join(fmt(x, scale) for x in v) + f" | {fmt(np.mean(v), scale)}"


def occupancy_table(rows: list[dict]) -> str:
    """Table 1: rows of {'method', 'gt', 'miou', 'ious' (18,)} -> markdown (values in %)."""
    assert len(_SHORT) == len(OCC3D_CLASSES) - 1
    head = "| Method | GT | mIoU | " + " | ".join(_SHORT) + " |"
    sep = "|" + "---|" * (3 + len(_SHORT))
    lines = [head, sep]
    for r in rows:
        cells = [fmt(v) for v in np.asarray(r["ious"])[:17]]
        lines.append(f"| {r['method']} | {r['gt']} | {fmt(r['miou'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def forecasting_table(rows: list[dict]) -> str:
    """Table 2: rows of {'method', 'input', 'aux', 'miou': {1: .., 2: .., 3: ..}, 'iou': {...}}."""
    lines = ["| Method | Input | Aux. Sup. | mIoU 1s | 2s | 3s | Avg. | IoU 1s | 2s | 3s | Avg. |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['input']} | {r.get('aux', 'None')} | "
                     f"{_horizons(r['miou'])} | {_horizons(r['iou'])} |")
    return "\n".join(lines)


def planning_table(rows: list[dict], convention: str = "single") -> str:
    """Table 3: rows of {'method', 'input', 'aux', 'l2': {1,2,3}, 'collision': {1,2,3}}.

    L2 in metres, collision rate in %. ``convention`` only labels the header.
    """
    lines = [f"| Method | Input | Aux. Sup. | L2 (m) 1s | 2s | 3s | Avg. | Collision (%) 1s | 2s | 3s "
             f"| Avg. |  ({convention})",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['method']} | {r['input']} | {r.get('aux', 'None')} | "
                     f"{_horizons(r['l2'], 1)} | {_horizons(r['collision'])} |")
    return "\n".join(lines)


def ablation_table(rows: list[dict]) -> str:
    """Table 6: rows of {'air_mask': bool, 'separate': bool, 'miou': float[, 'method': str]}.

    A ``Source`` column is added when any row names its ``method`` (ours beside the paper's)."""
    named = any("method" in r for r in rows)
    lines = ["| Air-Mask | Separate VAE | mIoU |" + (" Source |" if named else ""),
             "|---|---|---|" + ("---|" if named else "")]
    for r in rows:
        lines.append(f"| {'yes' if r['air_mask'] else '-'} | {'yes' if r['separate'] else '-'} | "
                     f"{fmt(r['miou'])} |" + (f" {r.get('method', '')} |" if named else ""))
    return "\n".join(lines)


def settings_table(rows: list[dict]) -> str:
    """Table 4 in the paper's layout: rows of {'latent', 'channels', 'codebook',
    'miou': {1,2,3} (fractions), 'l2': {1,2,3} (m)} -> forecasting mIoU (%) and planning L2."""
    lines = ["| Setting | mIoU 1s | 2s | 3s | Avg. | L2 (m) 1s | 2s | 3s | Avg. |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| ({r['latent']}^2, {r['channels']}, {r['codebook']}) | "
                     f"{_horizons(r['miou'])} | {_horizons(r['l2'], 1)} |")
    return "\n".join(lines)
