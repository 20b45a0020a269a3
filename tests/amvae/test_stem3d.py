"""The 3D-convolution stem (``--encoder 3d``, paper §III-B, Eq. 8 and 10): float64 gradchecks
of the stem and of a tokenizer built with it, the fold layouts, and mixing along the height."""

from dataclasses import replace

import numpy as np
import pytest

from rwref.amvae.class_embedding import embed_fold_forward
from rwref.amvae.grouped_vq import frozen_from_cache
from rwref.amvae.losses import lovasz_margin
from rwref.amvae.model import SceneTokenizer
from rwref.amvae.stem3d import Stem3D, folded_from_volume, volume_from_folded
from rwref.amvae.tokenizer_config import TokenizerConfig
from rwref.nn.gradcheck import assert_gradcheck_module

# 4 x 4 x 2 grid, E = 1, one-wide trunk: 276 parameters, so that a gradcheck of every entry
# stays around 3 s (a forward costs ~5 ms here, almost all of it per-op overhead). The
# stem's own check below uses two channels, which the fold layout needs to be exercised.
TINY_3D = TokenizerConfig(grid=(4, 4, 2), embed_dim=1, channels=(1,), downsample=2, code_dim=2,
                          codebook_size=3, groups=2, beta=0.7, lambda_lovasz=0.5, norm_groups=1,
                          encoder="3d")
SEED = 53   # occupancy and parameters whose Lovász inputs keep >= 1e-3 from every kink


def _occ(seed=SEED):
    rng = np.random.default_rng(seed)
    occ = rng.integers(0, 18, size=(1, 4, 4, 2)).astype(np.uint8)
    occ[0, :2, :, 1] = 17                     # a block of air, as above the ground
    return occ


def _randomised_stem(rng, channels):
    """Non-trivial GroupNorm affine (gamma != 1, beta != 0) and biases, so all are exercised."""
    stem = Stem3D(rng, channels, max_groups=2, dtype=np.float64)
    for k, v in stem.params.items():
        stem.params[k] = v + 0.3 * rng.standard_normal(v.shape)
    return stem


def test_stem_gradcheck_every_entry(rng):
    stem = _randomised_stem(rng, 2)
    assert set(stem.params) == {"conv1.W", "pre2.norm.gamma", "pre2.norm.beta", "conv2.W",
                                "conv2.b"}
    assert stem.params["conv1.W"].shape == (2, 2, 3, 3, 3)
    assert stem.params["conv2.W"].shape == (2, 2, 1, 1, 1)
    v = rng.standard_normal((2, 2, 3, 4, 3))                   # (B, C, Z, X, Y)
    y, _ = stem.forward(v)
    assert y.shape == v.shape
    report = assert_gradcheck_module(stem, {"v": v})
    assert {r.name for r in report.inputs} == {"v"} | set(stem.params)


def test_stem_is_the_identity_plus_its_convolutions(rng):
    """y = v + conv2(...): with the 1 x 1 x 1 convolution zero the stem returns its input."""
    stem = _randomised_stem(rng, 2)
    stem.params["conv2.W"][...] = 0.0
    stem.params["conv2.b"][...] = 0.0
    v = rng.standard_normal((1, 2, 3, 3, 2))
    np.testing.assert_array_equal(stem.forward(v)[0], v)
    with pytest.raises(ValueError, match=r"v: axis 1 has size 3, expected 2"):
        stem.forward(rng.standard_normal((1, 3, 3, 3, 2)))


def test_fold_layouts_match_the_class_embedding(rng):
    x = rng.standard_normal((2, 3 * 2, 4, 5))                 # Z = 3 heights of C = 2
    v = volume_from_folded(x, 3)
    assert v.shape == (2, 2, 3, 4, 5)                           # (B, C, Z, X, Y)
    for z in range(3):
        for c in range(2):
            np.testing.assert_array_equal(v[:, c, z], x[:, z * 2 + c])         # channel z C + c
    np.testing.assert_array_equal(folded_from_volume(v), x)
    # the embedding's fold and the stem's volume agree: v[b, :, z, i, j] = T[o[b, i, j, z]]
    o = rng.integers(0, 5, size=(1, 4, 5, 3))
    table = rng.standard_normal((5, 2))
    xe, _ = embed_fold_forward(o, table)
    np.testing.assert_array_equal(volume_from_folded(xe, 3), table[o].transpose(0, 4, 3, 1, 2))
    with pytest.raises(ValueError, match="not a multiple of the height Z=4"):
        volume_from_folded(x, 4)


def _height_response(stem, table, o, changed_voxel):
    """|change| of the stem's folded output per (z, i, j) when one voxel changes class."""
    i, j, z = changed_voxel
    o2 = o.copy()
    o2[0, i, j, z] = 17 if o[0, i, j, z] != 17 else 0
    Z = o.shape[3]

    def folded(grid):
        x, _ = embed_fold_forward(grid, table)
        if stem is None:                                       # --encoder 2d: no stem
            return x
        return folded_from_volume(stem.forward(volume_from_folded(x, Z))[0])

    d = np.abs(folded(o2) - folded(o))                         # (1, Z C, X, Y)
    return d.reshape(Z, table.shape[1], *o.shape[1:3]).max(axis=1)   # (Z, X, Y)


def test_stem_mixes_along_the_height_before_the_fold():
    """Changing one voxel's class changes the features at the heights above and below it.

    GroupNorm's statistics carry a small change to every voxel, so the test compares the
    column's neighbours with far voxels at the same heights: with the 3 x 3 x 3 kernel they
    change 26-45x more here, and two heights away (outside its reach) no more than far
    away. A stem that convolves only within each height (its Z taps zeroed) gets at most
    1x, and the 2D encoder's input (no stem) changes at the voxel's own height only.
    """
    rng = np.random.default_rng(3)
    table = rng.standard_normal((18, 2))
    o = rng.integers(0, 17, size=(1, 12, 12, 6))
    voxel = (6, 6, 2)

    def over_far(r, dz):
        near = min(r[2 - dz, 6, 6], r[2 + dz, 6, 6])           # same column, z -+ dz
        far = max(r[1, 0, 0], r[3, 0, 0], r[1, 11, 11], r[3, 11, 11])   # 6 voxels away
        assert far > 0                                         # GroupNorm reaches everywhere
        return near / far

    r = _height_response(_randomised_stem(rng, 2), table, o, voxel)
    assert over_far(r, 1) > 10
    assert over_far(r, 2) < 3                                 # one 3 x 3 x 3 conv: z -+ 1 only

    flat = _randomised_stem(np.random.default_rng(4), 2)
    flat.params["conv1.W"][:, :, [0, 2]] = 0.0                # the dz = -1, +1 taps (kz axis)
    assert over_far(_height_response(flat, table, o, voxel), 1) < 3

    r_2d = _height_response(None, table, o, voxel)
    assert r_2d[2, 6, 6] > 0 and np.count_nonzero(r_2d) == 1  # its own height only


def test_tokenizer_with_3d_stem_gradcheck_every_parameter():
    """Every parameter of the AM-VAE with ``encoder="3d"`` (stems included), Lovász term on."""
    model = SceneTokenizer(np.random.default_rng(SEED), TINY_3D, "amvae", dtype=np.float64)
    stems = {k for k in model.params if k.startswith(("enc_stem.", "dec_stem."))}
    assert {"enc_stem.conv1.W", "enc_stem.conv2.W", "dec_stem.conv1.W", "dec_stem.conv2.W"} <= stems
    assert model.params["enc_stem.conv1.W"].shape == (1, 1, 3, 3, 3)       # E -> E channels
    assert model.params["dec_stem.conv2.W"].shape == (1, 1, 1, 1, 1)
    occ = _occ()
    _, cache = model.forward(occ)
    assert all(c.stem is not None for c in cache.enc + cache.dec)
    for logits, target, rows in zip(cache.logits, cache.targets, cache.loss_rows):
        flat, t = logits.reshape(-1, logits.shape[-1]), target.reshape(-1)
        if rows is not None:
            flat, t = flat[rows], t[rows]
        assert lovasz_margin(flat, t) > 1e-4
    report = assert_gradcheck_module(model, {"occ": occ, "frozen": frozen_from_cache(cache.vq)},
                                     tol="model")
    assert {r.name for r in report.inputs} == set(model.params)


def test_2d_encoder_has_no_stem_and_3d_keeps_the_trunk_sizes():
    two = SceneTokenizer(np.random.default_rng(0), replace(TINY_3D, encoder="2d"), "amvae")
    three = SceneTokenizer(np.random.default_rng(0), TINY_3D, "amvae")
    assert not any("stem" in k for k in two.params)
    trunk = {k: v.shape for k, v in three.params.items() if "stem" not in k}
    assert trunk == {k: v.shape for k, v in two.params.items()}
    pred, idx = three.reconstruct(_occ())
    assert pred.shape == _occ().shape and idx.shape == (1, 2, 2, 2)
    assert np.array_equal(three.decode_indices(idx), pred)     # tokens alone reproduce o^


def test_reference_case_matches_the_code_and_central_differences():
    """``tiny_data/reference/v2/stem3d.npz`` (rwref/reference/cases_stem3d.py): recomputed
    from its stored inputs it gives the stored arrays, and its gradients match central
    differences of L = <folded, cotangent.folded> + <logits, cotangent.logits>."""
    from rwref.reference import io
    from rwref.reference.cases_stem3d import stem3d_arrays, stem3d_outputs

    stored = io.load_case(io.default_root() / "v2" / "stem3d.npz")
    fresh = stem3d_arrays(stored)
    assert set(fresh) == set(stored)
    for k in stored:
        np.testing.assert_allclose(fresh[k], stored[k], rtol=1e-9, atol=1e-11, err_msg=k)
    grads = [k for k in stored if k.startswith("grad.")]
    assert "grad.input.f" in grads and "grad.param.table" in grads and len(grads) == 12

    def loss(arrays):
        out, _ = stem3d_outputs(arrays)
        return sum(float(np.sum(out[k] * arrays[f"cotangent.{k}"])) for k in out)

    rng, eps = np.random.default_rng(0), 1e-6
    for key in grads:
        base_key = key[len("grad."):]
        g = stored[key]
        picks = {int(np.argmax(np.abs(g)))} | set(rng.choice(g.size, 2).tolist())
        for flat in picks:
            idx = np.unravel_index(flat, g.shape)
            trial = dict(stored)
            trial[base_key] = stored[base_key].copy()
            trial[base_key][idx] += eps
            up = loss(trial)
            trial[base_key][idx] -= 2 * eps
            numeric = (up - loss(trial)) / (2 * eps)
            assert abs(numeric - g[idx]) <= 1e-6 * max(abs(numeric), 1e-2 * np.abs(g).max()), \
                (key, idx, g[idx], numeric)
