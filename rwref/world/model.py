"""The multi-scale world model w (Eq. 17, 18): OccWorld's structure, sized down.

    w(T^0, ..., T^t) = T^{t+1}           (Eq. 17; every frame predicts the next one)

Forward, for B windows of T frames with G code indices per latent cell (H0 x W0):

    x_0   = TokenEmbedding(indices) + e^ego_t            scale-0 tokens; the ego input of
                                                         frame t is added at every cell
    x_0  <- SpatialMix(x_0)                              spatial aggregation at scale 0
    x_i   = Down_i(x_{i-1}),  i = 1..K                   spatial aggregation, stride 2
    z_i   = w_i(x_i)                                     sub-world model: L causal temporal
                                                         blocks per position (Eq. 18)
    u_K   = z_K;   u_i = UpMerge_i(u_{i+1}, z_i)         U-Net back to scale 0 with skips
    logits_{t,h,w,g,:} = LN(u_0) W_h^T + b_h             G softmax heads over the K codes
    disp_t = EgoBranch(e^ego, z_K, prev_disp)            the ego token and d_ego

``logits[:, t]`` are the prediction of frame t+1's code indices and ``disp[:, t]`` the
displacement from frame t to t+1 (in t's ego frame). Causality: convolutions, norms
and linears act per frame, and every temporal mixing is a causal attention, so
outputs at frame t depend only on inputs at frames <= t (a test checks it).

Adding e^ego_t to the scene is our choice (the paper gives none): it tells every cell
how the ego moved into this frame, which is how far the static world shifts. In a
rollout, the ego's own predictions are fed back (``rollout.py``), so they steer the
scene forecast too.

Backward: written out below in exact reverse order. Gradients meeting at one tensor
add up: z_K gets the up path and the ego aggregation; z_i (i < K) the skip and the
residual of UpMerge; e^ego the scene broadcast (sum over cells) and the ego branch;
x_i the sub-world model w_i and the next Down. Derivation: docs/derivations/world_model.md.

Shapes: indices (B, T, G, H0, W0) int; prev_disp (B, T, 2) float; command (B, T) int
or None -> logits (B, T, H0, W0, G, K), disp (B, T, 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..core.backend import BACKEND_NAMES
from ..core.spec import resolve_preset, spec_from_meta, spec_to_meta, spec_with_overrides
from ..nn.backend import resolve_ops
from ..core.checks import check_array
from ..nn.layer_norm import LayerNorm, LayerNormCache
from ..nn.linear import Linear, LinearCache
from ..nn.module import Module, prefix_grads

from .ego import EgoBranch, EgoBranchCache
from .embedding import (EgoInput, EgoInputCache, TokenEmbedding, TokenEmbeddingCache,
                        check_codebooks)
from .scales import Downsample, SpatialMix, SpatialMixCache, UpMerge
from .subworld import SubWorldModel

__all__ = ["WorldModelSpec", "WorldModel", "WorldModelCache"]


@dataclass(frozen=True)
class WorldModelSpec:
    """Everything that fixes the parameter shapes (stored in checkpoints, ``rwref.core.spec``)."""
    dim: int = 64                 # C at every scale
    heads: int = 4
    blocks_per_scale: int = 2     # L
    num_scales: int = 2           # K + 1
    ffn_mult: int = 2             # FFN hidden = ffn_mult * C (sized down from 4)
    max_frames: int = 10          # T_max input frames (history + future - 1)
    num_commands: int = 0         # 0: no command one-hot
    kernel: str = "numba"         # "numba" or "numpy" (the twin)

    def __post_init__(self):
        for name in ("dim", "heads", "blocks_per_scale", "num_scales", "ffn_mult", "max_frames"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.num_commands < 0:
            raise ValueError(f"num_commands must be >= 0, got {self.num_commands}")
        if self.dim % self.heads:
            raise ValueError(f"dim={self.dim} is not divisible by heads={self.heads}")
        if self.kernel not in BACKEND_NAMES:
            raise ValueError(f"kernel must be one of {', '.join(map(repr, BACKEND_NAMES))}, "
                             f"got {self.kernel!r}")

    @classmethod
    def from_preset(cls, preset, **overrides) -> "WorldModelSpec":
        """The preset's ``WorldConfig`` sizes, with ``max_frames`` the T - 1 input frames of
        its windows (history + future - 1); ``preset``: a ``Preset`` or its name."""
        p = resolve_preset(preset)
        c = p.world
        spec = cls(dim=c.dim, heads=c.heads, blocks_per_scale=c.blocks_per_scale,
                   num_scales=c.num_scales, max_frames=p.data.history + p.data.future - 1)
        return spec_with_overrides(spec, overrides, "world model spec")

    def to_meta(self) -> dict:
        return spec_to_meta(self)

    @classmethod
    def from_meta(cls, d: dict) -> "WorldModelSpec":
        return spec_from_meta(cls, d, "world model spec")


class WorldModelCache(NamedTuple):
    embed: TokenEmbeddingCache
    ego_in: EgoInputCache
    mix: SpatialMixCache
    down: tuple          # scales.DownsampleCache per scale 1..K
    sub: tuple           # subworld.SubWorldCache per scale 0..K
    up: tuple            # scales.UpMergeCache per scale 0..K-1 (by scale index)
    head_ln: LayerNormCache
    head: LinearCache
    ego: EgoBranchCache
    logits_shape: tuple  # (B, T, H0, W0, G, K)


class WorldModel(Module):
    """params: embed.*, ego_in.*, mix.*, down{i}.*, scale{i}.*, up{i}.*, head_ln.*, head.*, ego.*"""

    def __init__(self, rng: np.random.Generator, codebooks: np.ndarray, spec: WorldModelSpec,
                 dtype=np.float32):
        super().__init__()
        if spec.num_scales < 1:
            raise ValueError(f"WorldModel: num_scales must be >= 1, got {spec.num_scales}")
        check_codebooks(codebooks)
        self.spec = spec
        C = spec.dim
        G, K, _ = codebooks.shape
        self.groups, self.codebook_size = G, K
        self.add("embed", TokenEmbedding(rng, codebooks, C, spec.max_frames, dtype))
        self.add("ego_in", EgoInput(rng, C, spec.num_commands, dtype))
        self.add("mix", SpatialMix(rng, C, dtype, spec.kernel))
        for i in range(1, spec.num_scales):
            self.add(f"down{i}", Downsample(rng, C, dtype))
        for i in range(spec.num_scales):
            self.add(f"scale{i}", SubWorldModel(rng, C, spec.heads, spec.blocks_per_scale,
                                                spec.ffn_mult, spec.kernel, dtype))
        for i in range(spec.num_scales - 1):
            self.add(f"up{i}", UpMerge(rng, C, dtype, spec.kernel))
        self.add("head_ln", LayerNorm(C, dtype=dtype, ops=resolve_ops(spec.kernel)))
        self.add("head", Linear(rng, C, G * K, dtype=dtype))
        self.add("ego", EgoBranch(rng, C, spec.heads, spec.blocks_per_scale, spec.max_frames,
                                  spec.ffn_mult, spec.kernel, dtype))

    @property
    def codebooks(self) -> np.ndarray:
        return self.embed.codebooks

    def forward(self, indices, prev_disp, command=None, record: dict | None = None):
        """Teacher-forced pass over all T frames. Returns ({"logits", "disp"}, cache).

        ``record``: a dict that, if given, receives the intermediate features (embed,
        e_ego, x0 .. x_K, z0 .. z_K, u0 .. u_{K-1}) for inspection and reference outputs.
        """
        S = self.spec.num_scales
        x0, c_embed = self.embed.forward(indices)                    # (B, T, H, W, C)
        B, T, H, W, C = x0.shape
        check_array("prev_disp", prev_disp, (B, T, 2))
        e_ego, c_ego_in = self.ego_in.forward(prev_disp, command)   # (B, T, C)
        x0_embed = x0
        x0, c_mix = self.mix.forward(x0 + e_ego[:, :, None, None, :])
        xs = [x0]
        c_down = []
        for i in range(1, S):
            x, c = getattr(self, f"down{i}").forward(xs[-1])
            xs.append(x)
            c_down.append(c)
        zs, c_sub = [], []
        for i in range(S):
            z, c = getattr(self, f"scale{i}").forward(xs[i])
            zs.append(z)
            c_sub.append(c)
        u = zs[-1]
        c_up = [None] * (S - 1)
        for i in reversed(range(S - 1)):
            u, c_up[i] = getattr(self, f"up{i}").forward(u, zs[i])
            if record is not None:
                record[f"u{i}"] = u
        if record is not None:
            record.update({"embed": x0_embed, "e_ego": e_ego})
            record.update({f"x{i}": x for i, x in enumerate(xs)})
            record.update({f"z{i}": z for i, z in enumerate(zs)})
            record["u0"] = u
        n, c_hln = self.head_ln.forward(u)
        logits, c_head = self.head.forward(n)
        logits = logits.reshape(B, T, H, W, self.groups, self.codebook_size)
        disp, c_ego = self.ego.forward(e_ego, zs[-1], prev_disp)
        cache = WorldModelCache(c_embed, c_ego_in, c_mix, tuple(c_down), tuple(c_sub), tuple(c_up),
                                c_hln, c_head, c_ego, logits.shape)
        return {"logits": logits, "disp": disp}, cache

    def infer(self, indices, prev_disp, command=None, state: dict | None = None):
        """Inference on the newest frames with key/value caches (rollouts; no backward).

        ``indices`` (B, Tn, G, H0, W0), ``prev_disp`` (B, Tn, 2), ``command`` (B, Tn) or
        None are frames t0 .. t0 + Tn - 1, where t0 is the number of frames given to
        earlier calls with the same ``state`` (None: t0 = 0). Every layer but the
        temporal attentions acts frame by frame, so only the new frames are computed;
        the attentions read the cached keys and values of the earlier frames. The
        outputs equal those of :meth:`forward` on all frames (``tests/world/test_rollout.py``).
        Returns ({"logits" (B, Tn, H0, W0, G, K), "disp" (B, Tn, 2)}, state).
        """
        S = self.spec.num_scales
        state = {"t0": 0, "scales": [None] * S, "ego": None} if state is None else state
        t0 = state["t0"]
        x0, _ = self.embed.forward(indices, t0)
        B, T, H, W, C = x0.shape
        check_array("prev_disp", prev_disp, (B, T, 2))
        e_ego, _ = self.ego_in.forward(prev_disp, command)
        x0, _ = self.mix.forward(x0 + e_ego[:, :, None, None, :])
        xs = [x0]
        for i in range(1, S):
            xs.append(getattr(self, f"down{i}").forward(xs[-1])[0])
        zs, pasts = [], []
        for i in range(S):
            z, p = getattr(self, f"scale{i}").infer(xs[i], state["scales"][i])
            zs.append(z)
            pasts.append(p)
        u = zs[-1]
        for i in reversed(range(S - 1)):
            u, _ = getattr(self, f"up{i}").forward(u, zs[i])
        n, _ = self.head_ln.forward(u)
        logits, _ = self.head.forward(n)
        logits = logits.reshape(B, T, H, W, self.groups, self.codebook_size)
        disp, ego_past = self.ego.infer(e_ego, zs[-1], prev_disp, t0, state["ego"])
        return {"logits": logits, "disp": disp}, {"t0": t0 + T, "scales": pasts,
                                                    "ego": ego_past}

    def backward(self, douts: dict, cache: WorldModelCache):
        """douts {"logits", "disp"} -> ({"dprev_disp"}, grads with the keys of params)."""
        S = self.spec.num_scales
        B, T, H, W, G, K = cache.logits_shape
        grads = {}
        dlogits = douts["logits"].reshape(B, T, H, W, G * K)
        # --- ego branch (independent of the heads; its z_K gradient joins below)
        d_ego, g = self.ego.backward(douts["disp"], cache.ego)
        grads.update(prefix_grads("ego", g))
        de_ego = d_ego["de_ego"]
        dprev_disp = d_ego["dprev_disp"]
        # --- token heads
        dn, g = self.head.backward(dlogits, cache.head)
        grads.update(prefix_grads("head", g))
        du, g = self.head_ln.backward(dn["dx"], cache.head_ln)
        grads.update(prefix_grads("head_ln", g))
        du = du["dx"]
        # --- U-Net up path, scale 0 -> K (reverse of K -> 0)
        dzs = [None] * S
        for i in range(S - 1):
            d, g = getattr(self, f"up{i}").backward(du, cache.up[i])
            grads.update(prefix_grads(f"up{i}", g))
            dzs[i] = d["dskip"]
            du = d["dcoarse"]
        dzs[S - 1] = du + d_ego["dz_coarse"]
        # --- sub-world models and the down path, coarsest first
        dx_next = None
        for i in reversed(range(S)):
            d, g = getattr(self, f"scale{i}").backward(dzs[i], cache.sub[i])
            grads.update(prefix_grads(f"scale{i}", g))
            dx = d["dx"] if dx_next is None else d["dx"] + dx_next
            if i > 0:
                d, g = getattr(self, f"down{i}").backward(dx, cache.down[i - 1])
                grads.update(prefix_grads(f"down{i}", g))
                dx_next = d["dx"]
        d, g = self.mix.backward(dx, cache.mix)
        grads.update(prefix_grads("mix", g))
        dx0 = d["dx"]
        # --- inputs: x_0 = embed + e_ego broadcast over cells
        de_ego = de_ego + dx0.sum(axis=(2, 3))
        _, g = self.embed.backward(dx0, cache.embed)
        grads.update(prefix_grads("embed", g))
        d, g = self.ego_in.backward(de_ego, cache.ego_in)
        grads.update(prefix_grads("ego_in", g))
        dprev_disp = dprev_disp + d["dprev_disp"]
        return {"dprev_disp": dprev_disp}, grads
