"""The tokenizer's sizes: a preset's ``VAEConfig`` plus the grid, with study overrides.

    cfg = TokenizerConfig.from_preset(get_preset("tiny"))                 # 100x100x8 -> 25x25
    cfg = TokenizerConfig.from_preset(get_preset("tiny"), downsample=2)   # a Table 4 row

``latent_channels`` = G D is what the paper's Table 4 calls the "latent channel
dimension" (128 in the paper preset: G = 2 groups of D = 64). Overriding it keeps G
and changes D. ``downsample`` must be a power of two (one stride-2 level each).
``encoder`` and ``trunks`` choose the trunk's architecture (DESIGN.md §5, Eq. 8 and 10):
"2d" folds the height into channels at once (OccWorld), "3d" first runs a 3D-convolution
stem over (X, Y, Z) (``stem3d.py``); "shared" runs both passes of an air-mask variant
through one trunk, "separate" gives each pass its own (``variants.trunk_layout``).
The whole config goes into the checkpoint's meta (``to_meta`` / ``from_meta``, the checks of
``rwref.core.spec``), so a checkpoint rebuilds its model.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from ..core.spec import resolve_preset, spec_from_meta, spec_to_meta, spec_with_overrides

__all__ = ["TokenizerConfig", "ENCODERS", "TRUNKS", "LEGACY_VALUES"]

ENCODERS = ("2d", "3d")
TRUNKS = ("shared", "separate")
# Options checkpoints were written without before the option existed, and the behaviour
# those checkpoints were trained with (``from_meta`` fills them in).
LEGACY_VALUES = {"nair_target": "all", "encoder": "2d", "trunks": "shared"}


@dataclass(frozen=True)
class TokenizerConfig:
    grid: tuple                 # (X, Y, Z) occupancy grid
    embed_dim: int = 8          # E, class-embedding channels per height slice
    channels: tuple = (32, 64)  # encoder/decoder widths per resolution level
    downsample: int = 4         # X / h
    code_dim: int = 16          # D
    codebook_size: int = 128    # K (every codebook)
    groups: int = 2             # G code indices per latent cell
    beta: float = 1.0           # commitment weight (Eq. 16)
    lambda_lovasz: float = 1.0  # lambda1 (Eq. 19)
    attention: bool = False     # single-head spatial attention at latent resolution
    norm_groups: int = 8        # max GroupNorm groups (gcd with the width is used)
    # Which voxels score the non-air head (air-mask variants). "non_air" is DESIGN.md §5's
    # reading since v2: Eq. 14 reconstructs o_N-Air, the non-air voxels, so only they
    # score the head and air is the air head's job; the merge (Eq. 13) takes the argmax
    # over classes 0..16. "all" (every voxel, air ones with the air class) is the earlier
    # reading, kept as an ablation: it made the non-air pass a copy of the VQ-VAE.
    nair_target: str = "non_air"
    # "2d": class embedding folded into channels, 2D trunk (OccWorld). "3d": a 3D-convolution
    # stem over (X, Y, Z) before the fold and its mirror before the head (paper §III-B).
    encoder: str = "2d"
    # "shared": one trunk, the passes stacked on the batch axis. "separate": one trunk per
    # pass (the paper's "two distinct VQ-VAEs"); needs a variant with the air mask.
    trunks: str = "shared"

    def __post_init__(self):
        d = self.downsample
        if d < 1 or d & (d - 1):
            raise ValueError(f"downsample must be a power of two >= 1, got {d}")
        for name in ("embed_dim", "code_dim", "codebook_size", "groups", "norm_groups"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.nair_target not in ("all", "non_air"):
            raise ValueError(f"nair_target must be 'all' or 'non_air', got {self.nair_target!r}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder must be one of {', '.join(map(repr, ENCODERS))}, got "
                             f"{self.encoder!r}")
        if self.trunks not in TRUNKS:
            raise ValueError(f"trunks must be one of {', '.join(map(repr, TRUNKS))}, got "
                             f"{self.trunks!r}")
        if len(self.grid) != 3 or min(self.grid) < 1:
            raise ValueError(f"grid must be (X, Y, Z) with positive sizes, got {self.grid}")
        object.__setattr__(self, "grid", tuple(int(g) for g in self.grid))
        object.__setattr__(self, "channels", tuple(int(c) for c in self.channels))

    @property
    def n_down(self) -> int:
        return self.downsample.bit_length() - 1

    @property
    def latent_hw(self) -> tuple:
        h, w = self.grid[0], self.grid[1]
        for _ in range(self.n_down):
            h, w = (h + 1) // 2, (w + 1) // 2
        return (h, w)

    @property
    def latent_channels(self) -> int:
        return self.groups * self.code_dim

    @classmethod
    def from_preset(cls, preset, latent_channels: int | None = None, **overrides):
        """The preset's ``VAEConfig`` at its grid (``preset``: a ``Preset`` or its name);
        ``overrides`` replace fields, ``latent_channels`` sets G D (keeping G)."""
        p = resolve_preset(preset)
        v = p.vae
        cfg = cls(grid=tuple(p.grid.shape), embed_dim=v.embed_dim, channels=tuple(v.channels),
                  downsample=v.downsample, code_dim=v.code_dim, codebook_size=v.codebook_size,
                  groups=v.groups, beta=v.beta, lambda_lovasz=v.lambda_lovasz)
        cfg = spec_with_overrides(cfg, overrides, "tokenizer config")
        if latent_channels is not None:
            if latent_channels % cfg.groups:
                raise ValueError(f"latent_channels={latent_channels} is not divisible by "
                                 f"G={cfg.groups} groups")
            cfg = replace(cfg, code_dim=latent_channels // cfg.groups)
        return cfg

    def to_meta(self) -> dict:
        return spec_to_meta(self)

    @classmethod
    def from_meta(cls, d: dict) -> "TokenizerConfig":
        return spec_from_meta(cls, d, "tokenizer config", legacy=LEGACY_VALUES)
