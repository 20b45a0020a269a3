"""The paper's two tokenizer studies, scaled to a preset: Table 6 and Table 4.

Table 6 (ablation): the four variants (``variants.VARIANTS``) at one latent size.

Table 4 (tokenizer settings): (latent resolution, latent channels G D, codebook size K).
The paper's five rows around its base (50^2, 128, 512) on the 200 x 200 grid are

    base,  K / 2,  2 K,  (half resolution, 2x channels),  2x resolution

and ``hyper_settings`` makes the same five moves around a preset's own base
(tiny: (25^2, 32, 128) -> (25^2, 32, 64), (25^2, 32, 256), (13^2, 64, 128), (50^2, 32, 128)).
The paper reports forecasting and planning for these rows (they need the world
model); the tokenizer's own number here is its reconstruction mIoU.
"""

from __future__ import annotations

from ..config import Preset
from ..eval.tables import fmt

__all__ = ["ABLATION_VARIANTS", "hyper_settings", "hyper_table"]

# The rows of Table 6 in the paper's order: (variant, air mask, separate codebooks).
ABLATION_VARIANTS = ["vqvae", "airmask_only", "separate_only", "amvae"]


def hyper_settings(preset: Preset) -> list:
    """The five Table 4 rows for ``preset``: dicts of label, downsample, latent_channels, K."""
    v = preset.vae
    X = preset.grid.shape[0]
    C, K, d = v.groups * v.code_dim, v.codebook_size, v.downsample

    def row(down, channels, k):
        h = -(-X // down)
        return {"label": f"({h}^2, {channels}, {k})", "downsample": down,
                "latent_channels": channels, "codebook_size": k}

    rows = [row(d, C, K), row(d, C, K // 2), row(d, C, 2 * K), row(2 * d, 2 * C, K)]
    if d >= 2:
        rows.append(row(d // 2, C, K))
    return rows


def hyper_table(results: list) -> str:
    """Markdown: one row per evaluated checkpoint (``cli._setting`` label, both mIoUs)."""
    lines = ["| Setting | Variant | Occ3D mIoU (mask) | OccWorld mIoU | OccWorld IoU |",
             "|---|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['setting']} | {r['variant']} | {fmt(r['miou_occ3d'])} | "
                     f"{fmt(r['miou_occworld'])} | {fmt(r['iou_occworld'])} |")
    return "\n".join(lines)
