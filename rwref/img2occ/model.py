"""Img2Occ (paper §III-A): six images -> 3D semantic occupancy, trained through splatting.

The forward of one sample, end to end (Eq. numbers of DESIGN.md §2):

    [f, l]   = ImageEncoder(x)                  context (V, C, H/4, W/4), depth logits (V, D, ..)
    (stereo models only, ``ModelSpec.stereo``; ``stereo_head.py``:
     f'      = ImageEncoder(x_prev)[:C]         the previous keyframe's context, a constant
     l       = l + Conv1x1(stereo_cost(f, f'; K / 4, T_prev_from_cur, bin centres)))
    q        = softmax(l) over the D depth bins (per feature pixel)
    vol      = lift(f, q; voxel centres, K, cam_to_ego)        (C + 1, X*Y*Z)      lifting.py
               (vol[C] = e, the depth evidence: the averaged probability of the voxel's depth)
    (head, sem, h) = VoxelHead([vol, positional])              (X,Y,Z), (17,X,Y,Z), (w,X,Y,Z)
    density  = head + gamma log(e + 0.01)                      the evidence prior (below)
    per camera v, for the anchors n in its frustum:                                 anchors.py
        (o_vn, s_vn, sigma) = AnchorDecoder(density_n, sem_n, h_n, mu_n - c_v)
        (S_v, D_v, A_v) = render(mu, identity rotations, sigma, o_v, s_v; E_v, K_v)   Eq. 1-5
    L = L_sem(S, labels) + L_dep(D, depth labels)                                   Eq. 6-7
    (+ the same Eq. 6-7 on the cameras of neighbouring keyframes: ``multiframe.py``
     decodes frame t's Gaussians for them with ``decode_camera`` and renders them;
     the loss and rwref's auxiliary terms are composed in ``objective.py``)

The evidence prior. A voxel at the depth where the depth distributions of the
cameras that see it peak is likely a surface; e is that probability (scaled so a
uniform distribution gives 1). Adding gamma log(e + 0.01) (gamma learnable,
starting at 1) to the head's density logit lets the geometry follow the depth
net from the first steps: at initialisation q is uniform, e = 1 and the prior
is ~0; as L_dn and the rendering losses sharpen q, voxels off the predicted
surfaces get a logit ~4.6 lower (free) and those on it up to log D higher.
Backward: dgamma = sum ddensity log(e + eps), de = gamma ddensity / (e + eps).

Gaussians whose opacity for camera v is below 1/255 cannot pass the
compositor's alpha test (alpha <= o), so they are not handed to ``render`` at
all. That changes no output and no gradient (theirs is exactly 0) and makes
the rendering cheaper as the network learns which voxels are free.

Backward: ``render_backward`` per camera -> ``AnchorDecoder.backward`` ->
scatter-add into the per-voxel cotangents of (density, sem, h) ->
``VoxelHead.backward`` -> ``lift_backward`` -> softmax^T (dl = q (dq - <q, dq>)) ->
(stereo: ``StereoDepthHead.backward``, dl into the 1x1 conv and, through the cost, into
df; none into f') -> ``ImageEncoder.backward``.
Every parameter gets its gradient from both loss terms (``docs/derivations/img2occ.md``).

Non-differentiable points: those of the rasterizer (the alpha clamp and the
1/255 skip, the early stop T < 1e-4, the integer radius and tile cut;
``rwref/splat/composite_numpy.py``). The depth order never changes: the means
are the fixed voxel centres. The frustum and lifting masks are geometry only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..config import GridConfig
from ..core.spec import resolve_preset, spec_from_meta, spec_to_meta, spec_with_overrides
from ..core.checks import check_array
from ..nn.conv2d import Conv2d
from ..nn.module import Module, prefix_grads
from ..nn.softmax import stable_softmax
from ..splat.composite import ALPHA_MIN
from ..splat.render import render, render_backward
from .anchors import FREE_CHANNEL, NUM_CHANNELS, AnchorDecoder
from .blocks import conv_module_backward
from .encoder import STRIDE, ImageEncoder
from .geometry import NUM_POSITIONAL

Z2_SCALE = 40.0     # m: the second-moment channel renders (z / Z2_SCALE)^2 (values ~1)
EVIDENCE_EPS = 0.01  # the evidence prior's log(e + eps): -4.6 where no depth points here
from .lifting import DepthBins, lift_backward, lift_forward
from .multiframe import CameraGaussians
from .stereo_head import StereoDepthHead, feature_intrinsics
from .voxel_head import NUM_SEM_CLASSES, VoxelHead

__all__ = ["ModelSpec", "Img2Occ", "VolumeOutputs", "RenderedMaps", "Z2_SCALE"]


@dataclass(frozen=True)
class ModelSpec:
    """Everything needed to rebuild a model (stored in checkpoints' meta, ``rwref.core.spec``)."""
    feat_channels: int
    vox_channels: int
    mlp_hidden: int
    range_min: tuple
    range_max: tuple
    voxel_size: float
    image_hw: tuple
    num_cameras: int = 6
    depth_bins: int = 48          # D bins of the lifting's depth distribution
    depth_min: float = 1.0        # m, camera z of the first bin centre
    depth_max: float = 60.0       # m, camera z of the last bin centre
    stereo: bool = False          # temporal stereo depth head (stereo_head.py)

    def __post_init__(self):
        for name in ("feat_channels", "vox_channels", "mlp_hidden", "num_cameras", "depth_bins"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        lo, hi = tuple(self.range_min), tuple(self.range_max)
        if len(lo) != 3 or len(hi) != 3 or not all(a < b for a, b in zip(lo, hi)):
            raise ValueError(f"range_min / range_max must be (x, y, z) with min < max, got "
                             f"{self.range_min} / {self.range_max}")
        if not self.voxel_size > 0:
            raise ValueError(f"voxel_size must be > 0, got {self.voxel_size}")
        if len(self.image_hw) != 2 or min(self.image_hw) < 1:
            raise ValueError(f"image_hw must be (H, W) with positive sizes, got {self.image_hw}")
        if not 0 < self.depth_min < self.depth_max:
            raise ValueError(f"need 0 < depth_min < depth_max, got {self.depth_min}, "
                             f"{self.depth_max}")

    @property
    def bins(self) -> DepthBins:
        return DepthBins(float(self.depth_min), float(self.depth_max), int(self.depth_bins))

    @property
    def grid(self) -> GridConfig:
        return GridConfig(tuple(self.range_min), tuple(self.range_max), float(self.voxel_size))

    @classmethod
    def from_preset(cls, preset, **overrides) -> "ModelSpec":
        """The preset's image encoder, head and MLP widths, grid, image size and rig
        (``preset``: a ``Preset`` or its name); ``overrides`` replace fields."""
        p = resolve_preset(preset)
        c, g = p.img2occ, p.grid
        spec = cls(c.feat_channels, c.vox_channels, c.mlp_hidden, tuple(g.range_min),
                   tuple(g.range_max), float(g.voxel_size), tuple(p.images.hw), p.num_cameras)
        return spec_with_overrides(spec, overrides, "img2occ model spec")

    def to_meta(self) -> dict:
        return spec_to_meta(self)

    @classmethod
    def from_meta(cls, d: dict) -> "ModelSpec":
        # checkpoints written before the stereo head existed are monocular
        return spec_from_meta(cls, d, "img2occ model spec", legacy={"stereo": False})


class VolumeOutputs(NamedTuple):
    density_logit: np.ndarray   # (X, Y, Z)
    sem_logits: np.ndarray      # (17, X, Y, Z)
    scale_logits: np.ndarray    # (3, X, Y, Z) per-anchor log-scale modifiers
    features: np.ndarray        # (w, X, Y, Z)
    count: np.ndarray           # (X, Y, Z) cameras that see each voxel
    depth_logits: np.ndarray    # (V, D, H/4, W/4) the lifting's depth distribution logits
    sem2d_logits: np.ndarray    # (V, 17, H/4, W/4) the auxiliary 2D semantic head


class RenderedMaps(NamedTuple):
    semantic: np.ndarray        # (V, H, W, 18) class probabilities (Eq. 5)
    depth: np.ndarray           # (V, H, W) Eq. 4
    alpha: np.ndarray           # (V, H, W)
    num_gaussians: np.ndarray   # (V,) Gaussians handed to the rasterizer per camera
    depth2: np.ndarray | None = None  # (V, H, W) sum_i w_i (z_i / Z2_SCALE)^2, if asked for


class _VolumeCache(NamedTuple):
    encoder: tuple
    depth_probs: np.ndarray     # (V, D, Hf, Wf) softmax of the depth logits
    lift: tuple
    head: tuple
    shape: tuple
    log_e: np.ndarray           # (X, Y, Z) log(evidence + EVIDENCE_EPS)
    sem2d: tuple                # Conv2dCache of the auxiliary 2D semantic head
    stereo: tuple | None = None  # StereoHeadCache (stereo models only)


class _CameraCache(NamedTuple):
    idx: np.ndarray             # (M,) anchors in the frustum
    live: np.ndarray            # (M,) bool, opacity >= 1/255
    anchors: tuple              # AnchorCache
    render: tuple | None        # RenderCache (None if no live Gaussian)


class _ForwardCache(NamedTuple):
    volume: _VolumeCache
    cameras: tuple
    dtype: np.dtype
    depth2: bool = False


class Img2Occ(Module):
    """params under encoder., head., anchors., sem2d., prior_gain and, with ``spec.stereo``,
    stereo. (see the sub-modules)."""

    def __init__(self, rng: np.random.Generator, spec: ModelSpec, dtype=np.float32):
        super().__init__()
        self.spec = spec
        self.dtype = np.dtype(dtype)
        self.add("encoder", ImageEncoder(rng, spec.feat_channels, spec.depth_bins, dtype))
        self.add("head", VoxelHead(rng, spec.feat_channels + 1 + NUM_POSITIONAL,
                                   spec.vox_channels, dtype))
        self.add("anchors", AnchorDecoder(rng, spec.vox_channels, spec.mlp_hidden, dtype))
        self.params["prior_gain"] = np.ones(1, dtype)       # gamma of the evidence prior
        # auxiliary 2D semantics from the context features (trained by L_s2d, auxiliary_losses.py)
        self.add("sem2d", Conv2d(rng, spec.feat_channels, NUM_SEM_CLASSES, 1, dtype=dtype))
        self.background = np.zeros(NUM_CHANNELS, self.dtype)
        self.background[FREE_CHANNEL] = 1.0       # "free / sky" where nothing is hit
        if spec.stereo:          # zero-initialised: draws nothing from rng, starts monocular
            self.add("stereo", StereoDepthHead(spec.depth_bins, dtype))

    # ------------------------------------------------------------------ volume
    def volume_forward(self, inputs, backend: str = "numba"):
        """inputs: ``inputs.Img2OccInputs`` -> (VolumeOutputs, cache). Encoder, (stereo
        head,) lifting, head. ``backend`` picks the stereo cost's twin (stereo_head.py)."""
        geom = inputs.geometry
        X, Y, Z = self.spec.grid.shape
        enc, c_enc = self.encoder.forward(inputs.x)
        Cf = self.spec.feat_channels
        ctx = np.ascontiguousarray(enc[:, :Cf])     # the context features, one copy for all users
        logits, c_stereo = enc[:, Cf:], None
        if self.spec.stereo:
            feat_prev, T = self.previous_features(inputs)
            logits, c_stereo = self.stereo.forward(
                ctx, feat_prev, feature_intrinsics(geom.Ks), T, self.spec.bins.centres(), logits,
                backend)
        probs = stable_softmax(logits, axis=1)
        (vol, count), c_lift = lift_forward(ctx, probs,
                                            geom.coords, geom.in_front, geom.z, self.spec.bins)
        C = vol.shape[0]
        if vol.shape[1] != X * Y * Z:
            raise ValueError(f"geometry: {vol.shape[1]} voxels, the model's grid has {X * Y * Z}")
        seen = (count / max(inputs.x.shape[0], 1)).reshape(X, Y, Z)
        pos = geom.positional.copy()
        pos[-1] = seen                               # the "seen by" channel (see geometry.py)
        x3 = np.concatenate([vol.reshape(C, X, Y, Z), pos.astype(vol.dtype)], axis=0)[None]
        (dens_head, sem, scl, feat), c_head = self.head.forward(x3)
        # the depth-evidence prior: density_logit = head + gamma log(e + eps)
        log_e = np.log(vol[C - 1].reshape(X, Y, Z) + EVIDENCE_EPS)
        dens = dens_head + self.params["prior_gain"][0] * log_e
        s2d, c_s2d = self.sem2d.forward(ctx)
        out = VolumeOutputs(dens, sem, scl, feat, count.reshape(X, Y, Z), logits, s2d)
        return out, _VolumeCache(c_enc, probs, c_lift, c_head, (C, X, Y, Z), log_e, c_s2d,
                                 c_stereo)

    def previous_features(self, inputs):
        """A stereo model's previous keyframe: (context features f' (V, C, H/4, W/4),
        T_prev_from_cur (V, 4, 4)), checked. f' = the encoder on x_prev, forward only (its
        cache is dropped: f' is a constant), unless ``inputs.previous.features`` holds them."""
        prev = getattr(inputs, "previous", None)
        if prev is None:
            raise ValueError("inputs.previous: this is a stereo model (spec.stereo), it needs the "
                             "previous keyframe's images and poses (inputs.PreviousFrame; from a "
                             "data set: previous_frame.with_previous_frame)")
        x = inputs.x
        dims = check_array("x_prev (inputs.previous)", prev.x_prev, x.shape)
        if prev.x_prev.dtype != x.dtype:
            raise ValueError(f"x_prev (inputs.previous): dtype {prev.x_prev.dtype} differs from "
                             f"x's {x.dtype}")
        check_array("T_prev_from_cur (inputs.previous)", prev.T_prev_from_cur,
                    (x.shape[0], 4, 4), dims)
        Cf = self.spec.feat_channels
        if prev.features is not None:
            hw = tuple(n // STRIDE for n in x.shape[2:])
            check_array("features (inputs.previous)", prev.features, (x.shape[0], Cf) + hw)
            if prev.features.dtype != x.dtype:
                raise ValueError(f"features (inputs.previous): dtype {prev.features.dtype} "
                                 f"differs from x's {x.dtype}")
            return prev.features, prev.T_prev_from_cur
        enc_prev, _ = self.encoder.forward(prev.x_prev)
        return np.ascontiguousarray(enc_prev[:, :Cf]), prev.T_prev_from_cur

    def volume_backward(self, ddensity, dsem, dscale, dfeatures, cache: _VolumeCache,
                        ddepth_logits=None, dsem2d=None) -> dict:
        """Cotangents of VolumeOutputs (``ddepth_logits`` optional) -> grads of encoder. and head."""
        grads = {}
        d, g = self.head.backward(ddensity, dsem, dscale, dfeatures, cache.head)
        grads.update(prefix_grads("head", g))
        C, X, Y, Z = cache.shape
        gamma = self.params["prior_gain"][0]
        grads["prior_gain"] = np.array([np.sum(ddensity * cache.log_e)], ddensity.dtype)
        dvol = np.array(d["dx"][0, :C].reshape(C, X * Y * Z))
        # d log(e + eps) / de = 1 / (e + eps) = exp(-log_e)
        dvol[C - 1] += (gamma * ddensity * np.exp(-cache.log_e)).reshape(-1)
        lg = lift_backward(dvol, cache.lift)
        q, dq = cache.depth_probs, lg.ddepth_probs
        dlogits = q * (dq - np.sum(q * dq, axis=1, keepdims=True))     # softmax^T
        if ddepth_logits is not None:
            dlogits = dlogits + ddepth_logits
        dctx = lg.dfeatures
        if dsem2d is None:
            dsem2d = np.zeros(cache.sem2d.x_shape[:1] + (NUM_SEM_CLASSES,)
                              + cache.sem2d.x_shape[2:], dctx.dtype)
        d, g = conv_module_backward(self.sem2d, dsem2d, cache.sem2d)
        grads.update(prefix_grads("sem2d", g))
        dctx = dctx + d["dx"]
        if cache.stereo is not None:      # l = l_mono + conv(cost(f, f')): dl_mono = dl
            d, g = self.stereo.backward(dlogits, cache.stereo)
            grads.update(prefix_grads("stereo", g))
            dctx = dctx + d["dfeat_cur"]
            dlogits = d["dmono_logits"]
        _, g = self.encoder.backward(np.concatenate([dctx, dlogits], axis=1),
                                     cache.encoder, need_dx=False)
        grads.update(prefix_grads("encoder", g))
        return grads

    # ------------------------------------------------------------------ full forward
    def forward(self, inputs, backend: str = "numba", prune: bool = True,
                depth2: bool = False):
        """-> ((VolumeOutputs, RenderedMaps), cache). Renders every camera.

        ``prune=False`` hands every frustum Gaussian to the rasterizer, also those
        with opacity < 1/255 (same outputs and gradients; a test checks it).
        ``depth2=True`` renders one more channel, each Gaussian's (z / Z2_SCALE)^2
        (z its camera depth, a constant), i.e. the second moment of the ray
        termination depth sum_i w_i z_i^2 (for ``auxiliary_losses.termination_loss_forward``).
        """
        vout, vcache = self.volume_forward(inputs, backend)
        geom = inputs.geometry
        dt = vout.density_logit.dtype
        per_anchor = self.per_anchor(vout)
        H, W = geom.image_hw
        V = geom.viewmats.shape[0]
        semantic = np.empty((V, H, W, NUM_CHANNELS), dt)
        second = np.empty((V, H, W), dt) if depth2 else None
        bg = np.concatenate([self.background, np.zeros(1, dt)]) if depth2 else self.background
        depth = np.empty((V, H, W), dt)
        alpha = np.empty((V, H, W), dt)
        ngauss = np.zeros(V, np.int64)
        cams = []
        for v in range(V):
            g, cam = self.decode_camera(per_anchor, geom.centres, geom.frustum[v],
                                         geom.cam_centres[v], prune)
            ngauss[v] = g.opacities.shape[0]
            col = g.colors
            if depth2:                   # each Gaussian's camera z (a constant), squared and scaled
                z2 = (geom.z[v, cam.idx[cam.live]] / Z2_SCALE) ** 2
                col = np.concatenate([col, z2[:, None].astype(dt)], axis=1)
            out, rcache = render(g.means, g.quats, g.scales, g.opacities, col,
                                 geom.viewmats[v:v + 1], geom.Ks[v:v + 1], W, H,
                                 bg, backend=backend)
            semantic[v] = out.semantic[0, ..., :NUM_CHANNELS]
            depth[v], alpha[v] = out.depth[0], out.alpha[0]
            if depth2:
                second[v] = out.semantic[0, ..., NUM_CHANNELS]
            cams.append(cam._replace(render=rcache))
        maps = RenderedMaps(semantic, depth, alpha, ngauss, second)
        return (vout, maps), _ForwardCache(vcache, tuple(cams), dt, depth2)

    # ------------------------------------------------------------------ per camera
    @staticmethod
    def per_anchor(vout):
        """VolumeOutputs -> (density (N,), sem (N, 17), scale logits (N, 3), features (N, w))."""
        N = vout.density_logit.size
        return (vout.density_logit.reshape(N), vout.sem_logits.reshape(NUM_SEM_CLASSES, N).T,
                vout.scale_logits.reshape(3, N).T,
                vout.features.reshape(vout.features.shape[0], N).T)

    def decode_camera(self, per_anchor, centres, frustum, cam_centre, prune: bool = True):
        """The Gaussians one camera renders: the anchors of its frustum (N,) bool through
        the anchor decoder (``per_anchor(vout)``, voxel centres (N, 3), camera centre (3,),
        ego frame), those below 1/255 opacity pruned -> (CameraGaussians, camera cache)."""
        dens, sem, scl, feat = per_anchor
        dt = dens.dtype
        idx = np.nonzero(frustum)[0]
        rel = (centres[idx] - cam_centre).astype(dt)
        (o, col, sc), acache = self.anchors.forward(dens[idx], sem[idx], scl[idx], feat[idx],
                                                    rel, self.spec.voxel_size)
        live = o >= dt.type(ALPHA_MIN) if prune else np.ones(o.shape, bool)
        n_live = int(live.sum())
        quat = np.array([1.0, 0.0, 0.0, 0.0], dt)
        g = CameraGaussians(centres[idx[live]].astype(dt),
                            np.broadcast_to(quat, (n_live, 4)).copy(), sc[live], o[live],
                            col[live])
        return g, _CameraCache(idx, live, acache, None)

    def camera_backward(self, cam: _CameraCache, dopacities, dcolors, dscales, acc):
        """Cotangents of one camera's live Gaussians (M,), (M, >=18), (M, 3) (or None: none)
        -> the anchor decoder's backward, scatter-added into the per-anchor cotangents
        ``acc`` = (ddens (N,), dsem (N, 17), dscl (N, 3), dfeat (N, w)); -> its grads."""
        dt = acc[0].dtype
        M = cam.idx.size
        dop = np.zeros(M, dt)
        dcol = np.zeros((M, NUM_CHANNELS), dt)
        dsc = np.zeros((M, 3), dt)
        if dopacities is not None:
            dop[cam.live] = dopacities
            dcol[cam.live] = dcolors[:, :NUM_CHANNELS]   # a z^2 channel is a constant
            dsc[cam.live] = dscales
        d, g = self.anchors.backward(dop, dcol, dsc, cam.anchors)
        for a, key in zip(acc, ("ddensity", "dsem", "dscale_logits", "dfeatures")):
            a[cam.idx] += d[key]                 # idx has no repeats within a camera
        return g

    def backward(self, dsemantic, ddepth, cache: _ForwardCache, ddepth_logits=None,
                 dalpha=None, ddepth2=None, dsem2d=None, ddensity=None,
                 dvoxels=None) -> dict:
        """Cotangents of the rendered maps (V, H, W, 18), (V, H, W) (optionally of the depth
        logits (V, D, H/4, W/4), the alpha (V, H, W), after a ``depth2`` forward the
        second moment (V, H, W), the 2D semantic logits, the density logit (X, Y, Z) and
        those of more cameras' Gaussians, ``multiframe.VoxelCotangents``) -> grads."""
        C, X, Y, Z = cache.volume.shape
        N = X * Y * Z
        dt = cache.dtype
        w = self.spec.vox_channels
        check_array("dsemantic", dsemantic, (len(cache.cameras), None, None, NUM_CHANNELS),
                    finite=False)
        ddens = np.zeros(N, dt)
        dsem = np.zeros((N, NUM_SEM_CLASSES), dt)
        dscl = np.zeros((N, 3), dt)
        dfeat = np.zeros((N, w), dt)
        agrads = None
        for v, cam in enumerate(cache.cameras):
            dop = dcol = dsc = None
            if cam.live.any():
                ds = dsemantic[v:v + 1]
                if cache.depth2:
                    d2 = np.zeros_like(ddepth[v:v + 1]) if ddepth2 is None else ddepth2[v:v + 1]
                    ds = np.concatenate([ds, d2[..., None]], axis=-1)
                da = np.zeros_like(ddepth[v:v + 1]) if dalpha is None else dalpha[v:v + 1]
                rg = render_backward(ds, ddepth[v:v + 1], da, cam.render)
                dop, dcol, dsc = rg.dopacities, rg.dcolors, rg.dscales
            g = self.camera_backward(cam, dop, dcol, dsc, (ddens, dsem, dscl, dfeat))
            agrads = g if agrads is None else {k: agrads[k] + g[k] for k in g}
        if dvoxels is not None:                      # the Gaussians of more cameras
            check_array("dvoxels.ddensity", dvoxels.ddensity, (N,), finite=False)
            for a, b in zip((ddens, dsem, dscl, dfeat), dvoxels[:4]):
                a += b
            agrads = {k: agrads[k] + dvoxels.anchor_grads[k] for k in agrads}
        if ddensity is not None:                     # a loss on the volume itself
            check_array("ddensity", ddensity, (X, Y, Z), finite=False)
            ddens += ddensity.reshape(N).astype(dt)
        grads = self.volume_backward(ddens.reshape(X, Y, Z),
                                     np.ascontiguousarray(dsem.T).reshape(NUM_SEM_CLASSES, X, Y, Z),
                                     np.ascontiguousarray(dscl.T).reshape(3, X, Y, Z),
                                     np.ascontiguousarray(dfeat.T).reshape(w, X, Y, Z),
                                     cache.volume, ddepth_logits, dsem2d)
        grads.update(prefix_grads("anchors", agrads))
        return grads
