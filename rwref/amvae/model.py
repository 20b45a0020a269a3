"""The scene tokenizer: the AM-VAE and its ablations, the OccWorld VQ-VAE included (Eq. 8-16).

    model = SceneTokenizer(rng, TokenizerConfig.from_preset(preset), "amvae")
    loss, cache = model.forward(occ)            # occ (B, X, Y, Z) class ids 0..17
    _, grads = model.backward(1.0, cache)       # grads.keys() == model.params.keys()

Forward (P passes, see ``variants.py``; P = 2 with the air mask, else 1):

    inputs     o'_Air = 1 - I_M(o), o'_N-Air (Eq. 11-12)    or o itself
    x_p        = embed_fold(input_p, T_p)                   (B, Z E, X, Y), T_p = the pass's table
    x_p        = fold(stem_enc(unfold(x_p)))                 ``encoder="3d"`` only (``stem3d.py``)
    s          = q_phi([x_1; ...; x_P])                      encoder trunk(s) (Eq. 8); a shared
                                                             trunk sees the passes stacked on
                                                             the batch axis
    q, k*      = grouped VQ of s, G groups of D              codebook(s) of Eq. 9
    f          = p_theta(q)                                  decoder trunk(s) (Eq. 10)
    f_p        = fold(stem_dec(unfold(f_p)))                 ``encoder="3d"`` only
    logits_p   = tied head of f_p with T_p                   2 (air) or 18 classes
    L          = sum_p [CE + lambda1 Lovasz](logits_p, target_p)      (Eq. 14, 19)
                 + sum_g [L_cb_g + beta L_com_g]                      (Eq. 15, 16)
    o^         = merge_air(logits_air, logits_nair) (Eq. 13)  or argmax(logits)

Trunks (``variants.trunk_layout``): "shared" has one stem/encoder/decoder/stem chain
(``enc_stem.*``, ``enc.*``, ``dec.*``, ``dec_stem.*``) that every pass goes through;
"separate" has one chain per pass with the pass's name as suffix (``enc_air.*``,
``enc_nair.*``, ``dec_stem_air.*``, ...).

Backward: the reverse of the above, written out in :meth:`SceneTokenizer.backward`.
Each table T_p receives two gradients that add up: from its head (output side) and
from the embedding scatter-add (input side). The quantiser passes the decoder's
gradient straight through to the encoder (``grouped_vq.py``). Passes stacked through a
shared trunk share every trunk parameter, so those gradients are sums over the passes;
GroupNorm normalises per sample, so stacking on the batch axis is exactly separate
passes with the same weights.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..data.classes import FREE
from ..eval.occupancy_metrics import check_occupancy
from ..nn.backend import resolve_ops
from ..nn.module import Module, init_normal, prefix_grads

from .air_mask import merge_air, split_air
from .class_embedding import (embed_fold_backward, embed_fold_forward, tied_logits_backward,
                              tied_logits_forward)
from .decoder import Decoder2D
from .encoder import Encoder2D
from .grouped_vq import FrozenVQ, grouped_vq_backward, grouped_vq_forward, merge_groups
from .losses import recon_loss_backward, recon_loss_forward
from .stem3d import Stem3D, folded_from_volume, volume_from_folded
from .tokenizer_config import TokenizerConfig
from .variants import get_variant, layout, trunk_layout

__all__ = ["SceneTokenizer", "TokenizerCache", "TrunkCache", "passes_to_groups",
           "groups_to_passes", "parameter_counts"]


def passes_to_groups(s: np.ndarray, passes: int) -> np.ndarray:
    """(P B, Gp D, h, w) stacked passes -> (B, P Gp D, h, w) cells with all G = P Gp groups."""
    PB, C, h, w = s.shape
    B = PB // passes
    return np.ascontiguousarray(s.reshape(passes, B, C, h, w).transpose(1, 0, 2, 3, 4)
                                .reshape(B, passes * C, h, w))


def groups_to_passes(s: np.ndarray, passes: int) -> np.ndarray:
    """(B, P Gp D, h, w) -> (P B, Gp D, h, w), the inverse of :func:`passes_to_groups`."""
    B, GD, h, w = s.shape
    C = GD // passes
    return np.ascontiguousarray(s.reshape(B, passes, C, h, w).transpose(1, 0, 2, 3, 4)
                                .reshape(passes * B, C, h, w))


def _stack(parts: list) -> np.ndarray:
    return np.concatenate(parts, axis=0) if len(parts) > 1 else parts[0]


def parameter_counts(model: "SceneTokenizer") -> dict:
    """Parameter counts of a tokenizer by part, for comparing trunks at matched latent size.

    Returns {"embeddings", "encoder_stems", "encoders", "codebooks", "decoders",
    "decoder_stems", "total"} (ints) and "modules": {top-level name: count}, e.g.
    {"embed": .., "enc_air": .., "codebook_air": ..}. The latent (G D channels per cell,
    K codes per codebook) is the same for both trunk settings, so their difference is
    the trunks' own size.
    """
    modules: dict = {}
    for name, value in model.params.items():
        top = name.split(".", 1)[0]
        modules[top] = modules.get(top, 0) + int(value.size)
    parts = {"embeddings": 0, "encoder_stems": 0, "encoders": 0, "codebooks": 0,
             "decoders": 0, "decoder_stems": 0}
    for top, n in modules.items():
        for part, prefix in (("embeddings", "embed"), ("codebooks", "codebook"),
                             ("encoder_stems", "enc_stem"), ("decoder_stems", "dec_stem"),
                             ("encoders", "enc"), ("decoders", "dec")):
            if top.startswith(prefix):            # stems are tested before their trunks
                parts[part] += n
                break
        else:
            raise ValueError(f"parameter_counts: unknown module {top!r}")
    return {**parts, "total": sum(modules.values()), "modules": modules}


class TrunkCache(NamedTuple):
    stem: tuple | None     # Stem3DCache, None with encoder="2d"
    trunk: tuple           # EncoderCache or DecoderCache


class TokenizerCache(NamedTuple):
    embeds: list           # per pass: EmbedFoldCache
    enc: list              # per trunk: TrunkCache (stem before the 2D encoder)
    vq: tuple              # GroupedVQCache (its .v are the latents, .indices the tokens)
    dec: list              # per trunk: TrunkCache (stem after the 2D decoder)
    heads: list            # per pass: TiedLogitsCache
    recons: list           # per pass: ReconLossCache
    loss_rows: list        # per pass: the voxels (flat indices) its loss scores, None = all
    logits: list           # per pass: (B, X, Y, Z, V)
    targets: list          # per pass: (B, X, Y, Z) int
    s: np.ndarray          # (B, G D, h, w) encoder latents
    q: np.ndarray          # (B, G D, h, w) quantised latents
    indices: np.ndarray    # (B, G, h, w) code indices (the tokens)
    terms: dict            # named loss terms (floats)


class SceneTokenizer(Module):
    """params: embed.table (18, E), [embed_air.table (2, E)], codebook tables (K, D), and per
    trunk [enc_stem*.*], enc*.*, dec*.*, [dec_stem*.*] (module docstring)."""

    def __init__(self, rng: np.random.Generator, cfg: TokenizerConfig, variant: str = "amvae",
                 dtype=np.float32, kernel: str = "numba"):
        """``kernel``: "numba" runs GroupNorm, swish and the cross-entropy as the fused twins
        of ``rwref.nn.fast``, "numpy" as the reference ops (a run-time choice: not stored)."""
        super().__init__()
        self.kernel = resolve_ops(kernel).name
        self.cfg, self.variant = cfg, get_variant(variant)
        self.passes = layout(self.variant, cfg.groups)
        self.assignment = tuple(b for p in self.passes for b in p.codebooks)
        self.codebook_names = tuple(dict.fromkeys(self.assignment))
        X, Y, Z = cfg.grid
        E, D, K = cfg.embed_dim, cfg.code_dim, cfg.codebook_size
        group_per_pass = cfg.groups // len(self.passes)
        for p in self.passes:
            # N(0, 1) as PyTorch's nn.Embedding (OccWorld's class_embeds).
            self.params[f"{p.embedding}.table"] = init_normal(rng, (p.num_classes, E), 1.0, dtype)
        self.trunks = trunk_layout(self.variant, self.passes, cfg.trunks)
        stems = cfg.encoder == "3d"
        for t in self.trunks:
            if stems:
                self.add(t.name("enc_stem"), Stem3D(rng, E, cfg.norm_groups, dtype, kernel))
            self.add(t.name("enc"), Encoder2D(rng, Z * E, cfg.channels, cfg.n_down,
                                              group_per_pass * D, cfg.attention,
                                              cfg.norm_groups, dtype, kernel))
            self.add(t.name("dec"), Decoder2D(rng, group_per_pass * D, cfg.channels, cfg.n_down,
                                              Z * E, cfg.attention, cfg.norm_groups, dtype,
                                              kernel))
            if stems:
                self.add(t.name("dec_stem"), Stem3D(rng, E, cfg.norm_groups, dtype, kernel))
        for name in self.codebook_names:
            # N(0, 1) codes of the latents' order of magnitude; training replaces them by
            # encoder latents before the first step (codebooks.init_codebooks_from_latents).
            self.params[name] = init_normal(rng, (K, D), 1.0, dtype)

    # ---------------------------------------------------------------- helpers
    def check_grid(self, occ: np.ndarray) -> None:
        """occ must be an integer (B, X, Y, Z) grid of class ids 0..17 at the model's size."""
        if not isinstance(occ, np.ndarray) or occ.ndim != 4:
            raise ValueError(f"occ: expected a (B, X, Y, Z) class grid, got shape "
                             f"{getattr(occ, 'shape', type(occ).__name__)}")
        if tuple(occ.shape[1:]) != self.cfg.grid:
            raise ValueError(f"occ: grid shape {tuple(occ.shape[1:])} does not match the "
                             f"tokenizer's grid {self.cfg.grid} (X, Y, Z)")
        check_occupancy("occ", occ)

    def pass_grids(self, occ: np.ndarray) -> list:
        """Per pass, the input grid (= its target): o'_Air, o'_N-Air (Eq. 12) or o."""
        if self.variant.air_mask:
            o_air, o_nair = split_air(occ)
            return [o_air, o_nair]
        return [occ]

    def codebooks(self) -> dict:
        return {name: self.params[name] for name in self.codebook_names}

    def group_codebooks(self) -> np.ndarray:
        """(G, K, D): the codebook each group's indices point into (shared ones repeated)."""
        return np.stack([self.params[name] for name in self.assignment])

    # ---------------------------------------------------------------- forward
    def _rows(self, t, B: int) -> slice:
        """The batch rows of trunk ``t``'s passes in a (P B, ...) pass stack."""
        return slice(t.passes[0] * B, (t.passes[-1] + 1) * B)

    def encode(self, occ: np.ndarray):
        """occ (B, X, Y, Z) -> (s (B, G D, h, w), per-pass grids, embed caches, encoder
        caches (per trunk, TrunkCache))."""
        self.check_grid(occ)
        grids = self.pass_grids(occ)
        xs, embeds = [], []
        for p, grid in zip(self.passes, grids):
            x, c = embed_fold_forward(grid, self.params[f"{p.embedding}.table"])
            xs.append(x)
            embeds.append(c)
        Z = self.cfg.grid[2]
        parts, caches = [], []
        for t in self.trunks:        # trunks run their passes in pass order: parts stack them
            x, c_stem = _stack([xs[i] for i in t.passes]), None
            if self.cfg.encoder == "3d":
                v, c_stem = getattr(self, t.name("enc_stem")).forward(volume_from_folded(x, Z))
                x = folded_from_volume(v)
            s, c_trunk = getattr(self, t.name("enc")).forward(x)
            parts.append(s)
            caches.append(TrunkCache(c_stem, c_trunk))
        return passes_to_groups(_stack(parts), len(self.passes)), grids, embeds, caches

    def quantize(self, s: np.ndarray, frozen: FrozenVQ | None = None):
        """s (B, G D, h, w) -> ((q, indices, L_vq), GroupedVQCache)."""
        return grouped_vq_forward(s, self.codebooks(), self.assignment, self.cfg.beta, frozen)

    def decode(self, q: np.ndarray):
        """q (B, G D, h, w) -> (per-pass logits (B, X, Y, Z, V), decoder caches (per trunk,
        TrunkCache), head caches)."""
        qp = groups_to_passes(q, len(self.passes))
        B, Z = q.shape[0], self.cfg.grid[2]
        parts, c_dec = [], []
        for t in self.trunks:
            f, c_trunk = getattr(self, t.name("dec")).forward(qp[self._rows(t, B)],
                                                              self.cfg.grid[:2])
            c_stem = None
            if self.cfg.encoder == "3d":
                v, c_stem = getattr(self, t.name("dec_stem")).forward(volume_from_folded(f, Z))
                f = folded_from_volume(v)
            parts.append(f)
            c_dec.append(TrunkCache(c_stem, c_trunk))
        f = _stack(parts)
        logits, heads = [], []
        for i, p in enumerate(self.passes):
            lg, c = tied_logits_forward(f[i * B:(i + 1) * B], self.params[f"{p.embedding}.table"],
                                        self.cfg.grid[2])
            logits.append(lg)
            heads.append(c)
        return logits, c_dec, heads

    def forward(self, occ: np.ndarray, frozen: FrozenVQ | None = None):
        """occ (B, X, Y, Z) int -> (L_VAE (float), TokenizerCache). ``frozen``: gradcheck surrogate."""
        s, grids, embeds, c_enc = self.encode(occ)
        (q, indices, l_vq), c_vq = self.quantize(s, frozen)
        logits, c_dec, heads = self.decode(q)
        recons, terms, loss = [], {"vq": l_vq}, l_vq
        loss_rows = []
        for p, lg, target in zip(self.passes, logits, grids):
            flat_logits, flat_target = lg.reshape(-1, p.num_classes), target.reshape(-1)
            rows = None
            if p.name == "nair" and self.cfg.nair_target == "non_air":
                rows = np.flatnonzero(flat_target != FREE)        # air is the air head's job
                flat_logits, flat_target = flat_logits[rows], flat_target[rows]
            if flat_target.size:
                (l, ce, lov), c = recon_loss_forward(flat_logits, flat_target,
                                                     self.cfg.lambda_lovasz, self.kernel)
            else:                                                 # a batch of pure air
                (l, ce, lov), c = (0.0, 0.0, 0.0), None
            recons.append(c)
            loss_rows.append(rows)
            terms[f"ce_{p.name}"], terms[f"lovasz_{p.name}"] = ce, lov
            loss += l
        terms["codebook"], terms["commitment"] = float(c_vq.terms[:, 0].sum()), float(c_vq.terms[:, 1].sum())
        cache = TokenizerCache(embeds, c_enc, c_vq, c_dec, heads, recons, loss_rows, logits,
                               grids, s, q, indices, terms)
        return float(loss), cache

    # ---------------------------------------------------------------- backward
    def backward(self, dloss, cache: TokenizerCache):
        """dloss (scalar) -> ({}, grads) with the keys of ``self.params``."""
        dloss = float(dloss)
        grads = {}
        tables = {}
        dfs = []
        for p, c_rec, rows, c_head in zip(self.passes, cache.recons, cache.loss_rows,
                                          cache.heads):
            shape = c_head.F.shape[:-1] + (p.num_classes,)
            if rows is None:
                dlogits = recon_loss_backward(dloss, c_rec).dlogits.reshape(shape)
            else:                                   # only the scored voxels get a gradient
                dflat = np.zeros((int(np.prod(shape[:-1])), p.num_classes), c_head.F.dtype)
                if c_rec is not None:
                    dflat[rows] = recon_loss_backward(dloss, c_rec).dlogits
                dlogits = dflat.reshape(shape)
            g = tied_logits_backward(dlogits, c_head)
            dfs.append(g.df)
            tables[p.embedding] = g.dtable                    # output side of the tied table
        df = _stack(dfs)
        B, Z, P = cache.s.shape[0], self.cfg.grid[2], len(self.passes)

        def back(name, d, c):
            dd, g = getattr(self, name).backward(d, c)
            grads.update(prefix_grads(name, g))
            return dd

        ds_parts = []
        for t, c in zip(self.trunks, cache.dec):
            d = df[self._rows(t, B)]
            if c.stem is not None:
                d = folded_from_volume(back(t.name("dec_stem"), volume_from_folded(d, Z),
                                            c.stem)["dv"])
            ds_parts.append(back(t.name("dec"), d, c.trunk)["ds"])
        g_vq = grouped_vq_backward(passes_to_groups(_stack(ds_parts), P), dloss, cache.vq)
        grads.update(g_vq.dcodebooks)
        ds = groups_to_passes(g_vq.ds, P)
        dx_parts = []
        for t, c in zip(self.trunks, cache.enc):
            d = back(t.name("enc"), ds[self._rows(t, B)], c.trunk)["dx"]
            if c.stem is not None:
                d = folded_from_volume(back(t.name("enc_stem"), volume_from_folded(d, Z),
                                            c.stem)["dv"])
            dx_parts.append(d)
        dx = _stack(dx_parts)
        for i, (p, c_emb) in enumerate(zip(self.passes, cache.embeds)):
            # Input side of the tied table: the scatter-add of the embedding lookup.
            tables[p.embedding] = tables[p.embedding] + embed_fold_backward(
                dx[i * B:(i + 1) * B], c_emb).dtable
        for name, dt in tables.items():
            grads[f"{name}.table"] = dt
        return {}, grads

    # -------------------------------------------------------------- inference
    def predict_from_logits(self, logits: list) -> np.ndarray:
        """Per-pass logits -> the reconstructed class grid (B, X, Y, Z) uint8 (Eq. 13 or argmax)."""
        if self.variant.air_mask:
            return merge_air(logits[0], logits[1], class_axis=-1,
                             non_air_only=self.cfg.nair_target == "non_air")
        return np.argmax(logits[0], axis=-1).astype(np.uint8)

    def reconstruct(self, occ: np.ndarray):
        """occ (B, X, Y, Z) -> (o^ (B, X, Y, Z) uint8, indices (B, G, h, w)); no loss terms."""
        s, *_ = self.encode(occ)
        (q, indices, _), _ = self.quantize(s)
        logits, _, _ = self.decode(q)
        return self.predict_from_logits(logits), indices

    def tokens(self, occ: np.ndarray) -> np.ndarray:
        """occ (B, X, Y, Z) -> code indices (B, G, h, w) int64 (the world model's tokens)."""
        s, *_ = self.encode(occ)
        return self.quantize(s)[0][1]

    def tokens_batched(self, occ: np.ndarray, batch: int = 4) -> np.ndarray:
        """:meth:`tokens` over many samples (S, X, Y, Z), ``batch`` at a time -> (S, G, h, w)."""
        return np.concatenate([self.tokens(occ[i:i + batch]) for i in range(0, len(occ), batch)])

    def decode_indices(self, indices: np.ndarray) -> np.ndarray:
        """indices (B, G, h, w) -> o^ (B, X, Y, Z) uint8 (for decoding forecast tokens)."""
        G = len(self.assignment)
        if indices.ndim != 4 or indices.shape[1] != G or tuple(indices.shape[2:]) != self.cfg.latent_hw:
            raise ValueError(f"indices: expected (B, G={G}, h, w) = (B, {G}, "
                             f"{self.cfg.latent_hw[0]}, {self.cfg.latent_hw[1]}), got {indices.shape}")
        K = self.cfg.codebook_size
        if indices.size and (indices.min() < 0 or indices.max() >= K):
            raise ValueError(f"indices: values must be in [0, {K}), got {indices.min()}..{indices.max()}")
        codes = np.stack([self.params[name][indices[:, g]] for g, name in enumerate(self.assignment)],
                         axis=1)                                      # (B, G, h, w, D)
        logits, _, _ = self.decode(merge_groups(codes))
        return self.predict_from_logits(logits)

