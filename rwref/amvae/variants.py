"""The four tokenizer variants of the paper's Table 6 and how their latents are laid out.

Two switches (DESIGN.md §5):

* ``air_mask``: split the input into o'_Air and o'_N-Air (Eq. 12), run two passes
  through the trunk (Eq. 8, 10; one shared or one each, see "Trunks" below) and merge
  the heads (Eq. 13). Off: one pass with an 18-class head.
* ``separate_codebooks``: the two passes use two codebooks C_Air, C_N-Air (Eq. 9)
  instead of one shared codebook. With ``air_mask`` off: the latent channels are
  split in half, each half with its own codebook.

The total latent size is the same for all four: every latent cell carries G code
indices of D channels each (G D channels). With G = 2 (the presets):

    variant         passes         groups per pass   codebooks (group -> codebook)
    vqvae           1 (18 classes)  2                 g0, g1 -> "codebook"      (one K)
    separate_only   1 (18 classes)  2                 g0 -> "codebook_0", g1 -> "codebook_1"
    airmask_only    air, non-air    1 each            g0 (air), g1 (non-air) -> "codebook"
    amvae           air, non-air    1 each            g0 -> "codebook_air", g1 -> "codebook_nair"

Every codebook has K entries (K_a = K_n = K), so every variant has K choices per
index and the same number of bits per cell, G log2 K. A token file stores the G
indices of a cell in this group order and the per-group codebooks (G, K, D).

Trunks (``TokenizerConfig.trunks``, :func:`trunk_layout`): "shared" runs every pass
through one encoder/decoder trunk (parameters ``enc.*``, ``dec.*``) with the passes
stacked on the batch axis; "separate" gives each pass of an air-mask variant its own
trunk (``enc_air.*``, ``dec_air.*``, ``enc_nair.*``, ``dec_nair.*``: the paper's "two
distinct VQ-VAEs"). Either way a pass's encoder ends in (G / P) D channels, so the
latent per cell is G D channels in both: the two are compared at matched latent size,
and "separate" has one more trunk's worth of parameters (``model.parameter_counts``).
A one-pass variant has nothing to separate: "separate" is refused for it.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..data.classes import NUM_OCC3D_CLASSES

__all__ = ["Variant", "VARIANTS", "get_variant", "Pass", "layout", "Trunk", "trunk_layout"]


@dataclass(frozen=True)
class Variant:
    name: str
    air_mask: bool
    separate_codebooks: bool


VARIANTS = {
    "vqvae": Variant("vqvae", air_mask=False, separate_codebooks=False),
    "airmask_only": Variant("airmask_only", air_mask=True, separate_codebooks=False),
    "separate_only": Variant("separate_only", air_mask=False, separate_codebooks=True),
    "amvae": Variant("amvae", air_mask=True, separate_codebooks=True),
}


def get_variant(name: str) -> Variant:
    if name not in VARIANTS:
        raise ValueError(f"unknown tokenizer variant {name!r}; choose one of {sorted(VARIANTS)}")
    return VARIANTS[name]


@dataclass(frozen=True)
class Pass:
    """One trip through a trunk: its input embedding, head size and groups."""
    name: str              # "air", "nair" or "occ"
    embedding: str         # parameter prefix of its (tied) class embedding
    num_classes: int       # V of the embedding = logits of the head
    codebooks: tuple       # codebook name of each of its groups


def layout(variant: Variant, groups: int) -> list:
    """The passes of a variant for G = ``groups`` code indices per cell."""
    if groups < 1:
        raise ValueError(f"groups: need G >= 1, got {groups}")
    split = variant.air_mask or variant.separate_codebooks
    if split and groups % 2:
        raise ValueError(f"variant {variant.name!r} splits the latent in two: G={groups} must be even")
    half = groups // 2
    if variant.air_mask:
        if variant.separate_codebooks:
            air, nair = ("codebook_air",) * half, ("codebook_nair",) * half
        else:
            air = nair = ("codebook",) * half
        return [Pass("air", "embed_air", 2, air),
                Pass("nair", "embed", NUM_OCC3D_CLASSES, nair)]
    if variant.separate_codebooks:
        books = ("codebook_0",) * half + ("codebook_1",) * half
    else:
        books = ("codebook",) * groups
    return [Pass("occ", "embed", NUM_OCC3D_CLASSES, books)]


@dataclass(frozen=True)
class Trunk:
    """One encoder/decoder trunk and the passes (indices into ``layout``) it runs, in order."""
    suffix: str            # "" for the shared trunk, "_air" / "_nair" for a pass's own
    passes: tuple

    def name(self, role: str) -> str:
        """Parameter prefix of one of its modules: role "enc", "dec", "enc_stem", "dec_stem"."""
        return role + self.suffix


def trunk_layout(variant: Variant, passes: list, trunks: str) -> list:
    """The trunks of a model: ``trunks`` = "shared" (one for all passes) or "separate"."""
    if trunks == "shared":
        return [Trunk("", tuple(range(len(passes))))]
    if trunks == "separate":
        if not variant.air_mask or len(passes) < 2:
            raise ValueError(f"trunks='separate' gives the air and the non-air pass a trunk each, "
                             f"but variant {variant.name!r} has no air mask and a single pass; "
                             f"use trunks='shared' or an air-mask variant (amvae, airmask_only)")
        return [Trunk(f"_{p.name}", (i,)) for i, p in enumerate(passes)]
    raise ValueError(f"trunks must be 'shared' or 'separate', got {trunks!r}")
