"""One trunk or two (``--trunks shared|separate``): float64 gradchecks, independence of the
separate trunks, parameter names and counts at matched latent size, refused settings."""

from dataclasses import replace

import numpy as np
import pytest

from rwref.amvae.grouped_vq import frozen_from_cache
from rwref.amvae.losses import lovasz_margin
from rwref.amvae.model import SceneTokenizer, parameter_counts
from rwref.amvae.tokenizer_config import TokenizerConfig
from rwref.nn.gradcheck import assert_gradcheck, assert_gradcheck_module

# As tests/amvae/test_stem3d.py, the smallest trunk (E = 1, one channel), here without a
# stride-2 level (the down/up blocks are checked in test_model.py and test_blocks.py):
# 260 parameters with two trunks, so that a gradcheck of every entry stays around 4 s.
TINY_SEPARATE = TokenizerConfig(grid=(4, 4, 2), embed_dim=1, channels=(1,), downsample=1,
                                code_dim=2, codebook_size=3, groups=2, beta=0.7,
                                lambda_lovasz=0.5, norm_groups=1, trunks="separate")
# Two channels everywhere for the tests that only run forwards.
WIDER = TokenizerConfig(grid=(8, 8, 2), embed_dim=2, channels=(2, 2), downsample=2, code_dim=2,
                        codebook_size=4, groups=2, norm_groups=2)
SEED = 53   # occupancy and parameters whose Lovász inputs keep >= 1e-3 from every kink


def _occ(grid=(4, 4, 2), seed=SEED):
    rng = np.random.default_rng(seed)
    occ = rng.integers(0, 18, size=(1,) + grid).astype(np.uint8)
    occ[0, :grid[0] // 2, :, -1] = 17         # a block of air, as above the ground
    return occ


def _assert_lovasz_margins(cache):
    for logits, target, rows in zip(cache.logits, cache.targets, cache.loss_rows):
        flat, t = logits.reshape(-1, logits.shape[-1]), target.reshape(-1)
        if rows is not None:
            flat, t = flat[rows], t[rows]
        assert lovasz_margin(flat, t) > 1e-4


def test_separate_trunks_gradcheck_every_parameter():
    model = SceneTokenizer(np.random.default_rng(SEED), TINY_SEPARATE, "amvae", dtype=np.float64)
    occ = _occ()
    _, cache = model.forward(occ)
    assert len(cache.enc) == len(cache.dec) == 2                # one cache per trunk
    _assert_lovasz_margins(cache)
    report = assert_gradcheck_module(model, {"occ": occ, "frozen": frozen_from_cache(cache.vq)},
                                     tol="model")
    assert {r.name for r in report.inputs} == set(model.params)


def test_3d_stems_with_separate_trunks_directional_gradcheck():
    """Both options at once, checked along one random unit direction u of all parameters:
    L(t) = loss(params + t u), dL/dt = sum_k <grads_k, u_k> (two forwards, not thousands).
    u has norm 1 so that the step eps moves the parameters by eps, as a per-entry check does
    (an N(0, 1) entry each would move them by eps sqrt(#params): 2e-3 truncation error)."""
    cfg = replace(TINY_SEPARATE, encoder="3d")
    model = SceneTokenizer(np.random.default_rng(SEED), cfg, "amvae", dtype=np.float64)
    assert {"enc_stem_air.conv1.W", "enc_stem_nair.conv1.W", "dec_stem_air.conv2.W",
            "dec_stem_nair.conv2.W"} <= set(model.params)
    occ = _occ()
    _, cache = model.forward(occ)
    _assert_lovasz_margins(cache)
    frozen = frozen_from_cache(cache.vq)
    base = {k: v.copy() for k, v in model.params.items()}
    rng = np.random.default_rng(0)
    u = {k: rng.standard_normal(v.shape) for k, v in base.items()}
    norm = np.sqrt(sum(float((v ** 2).sum()) for v in u.values()))
    u = {k: v / norm for k, v in u.items()}

    def forward(t):
        for k in base:
            model.params[k] = base[k] + t[0] * u[k]
        return model.forward(occ, frozen)

    def backward(dloss, c):
        grads = model.backward(dloss, c)[1]
        return {"dt": np.array([sum(float((grads[k] * u[k]).sum()) for k in u)])}

    try:
        report = assert_gradcheck(forward, backward, {"t": np.zeros(1)}, tol="model")
    finally:
        model.params.update(base)
    assert report.inputs[0].name == "t" and abs(report.inputs[0].analytic) > 1e-2


@pytest.mark.parametrize("variant", ["amvae", "airmask_only"])
def test_separate_trunks_have_independent_parameters(variant):
    """Perturbing one pass's trunk leaves the other pass's logits bit for bit unchanged
    (with a shared trunk, the same perturbation moves both heads)."""
    occ = _occ(WIDER.grid)
    for encoder in ("2d", "3d"):
        model = SceneTokenizer(np.random.default_rng(1), replace(WIDER, encoder=encoder,
                                                                 trunks="separate"), variant,
                               dtype=np.float64)
        _, ref = model.forward(occ)
        for moved, still in ((0, 1), (1, 0)):                 # pass 0 = air, pass 1 = non-air
            name = model.passes[moved].name
            trunk = [k for k in model.params if k.split(".", 1)[0].endswith(f"_{name}")
                     and not k.startswith(("embed", "codebook"))]
            assert any(k.startswith(f"enc_{name}.") for k in trunk)
            assert any(k.startswith(f"dec_{name}.") for k in trunk)
            assert (encoder == "3d") == any(k.startswith(f"enc_stem_{name}.") for k in trunk)
            saved = {k: model.params[k].copy() for k in trunk}
            rng = np.random.default_rng(2)
            for k in trunk:
                model.params[k] = model.params[k] + 0.5 * rng.standard_normal(saved[k].shape)
            _, out = model.forward(occ)
            model.params.update(saved)
            assert np.array_equal(out.logits[still], ref.logits[still]), (encoder, name)
            assert np.array_equal(out.indices[:, still], ref.indices[:, still])
            assert np.abs(out.logits[moved] - ref.logits[moved]).max() > 1e-3

    shared = SceneTokenizer(np.random.default_rng(1), WIDER, variant, dtype=np.float64)
    _, ref = shared.forward(occ)
    rng = np.random.default_rng(2)
    for k in [k for k in shared.params if k.startswith("enc.")]:
        shared.params[k] = shared.params[k] + 0.5 * rng.standard_normal(shared.params[k].shape)
    _, out = shared.forward(occ)
    assert all(np.abs(out.logits[p] - ref.logits[p]).max() > 1e-3 for p in (0, 1))


def test_parameter_counts_at_matched_latent_size():
    shared = SceneTokenizer(np.random.default_rng(0), WIDER, "amvae")
    separate = SceneTokenizer(np.random.default_rng(0), replace(WIDER, trunks="separate"), "amvae")
    ps, pp = parameter_counts(shared), parameter_counts(separate)
    assert set(ps["modules"]) == {"embed", "embed_air", "enc", "dec", "codebook_air",
                                  "codebook_nair"}
    assert set(pp["modules"]) == {"embed", "embed_air", "enc_air", "dec_air", "enc_nair",
                                  "dec_nair", "codebook_air", "codebook_nair"}
    # the latent is the same: each pass's encoder ends in (G / P) D channels either way
    assert (separate.params["enc_air.conv_out.W"].shape
            == separate.params["enc_nair.conv_out.W"].shape
            == shared.params["enc.conv_out.W"].shape)
    s_sh, s_sep = shared.encode(_occ(WIDER.grid))[0], separate.encode(_occ(WIDER.grid))[0]
    assert s_sh.shape == s_sep.shape == (1, WIDER.groups * WIDER.code_dim) + WIDER.latent_hw
    # one more trunk, nothing else
    assert pp["total"] - ps["total"] == ps["encoders"] + ps["decoders"]
    for part in ("embeddings", "codebooks"):
        assert pp[part] == ps[part]
    assert ps["total"] == shared.num_params() and pp["total"] == separate.num_params()
    assert sum(v for k, v in pp.items() if k not in ("total", "modules")) == pp["total"]
    three = parameter_counts(SceneTokenizer(np.random.default_rng(0),
                                            replace(WIDER, encoder="3d"), "amvae"))
    stem = 2 * 2 * 27 + (2 * 2 + 2) + 2 * 2     # 3x3x3 conv, 1x1x1 conv + bias, a GroupNorm
    assert three["encoder_stems"] == three["decoder_stems"] == stem
    assert three["total"] == ps["total"] + 2 * stem


@pytest.mark.parametrize("variant", ["vqvae", "separate_only"])
def test_separate_trunks_need_the_air_mask(variant):
    with pytest.raises(ValueError, match=rf"trunks='separate'.*{variant!r} has no air mask"):
        SceneTokenizer(np.random.default_rng(0), replace(WIDER, trunks="separate"), variant)


def test_unknown_option_values_are_named():
    with pytest.raises(ValueError, match=r"encoder must be one of '2d', '3d', got '4d'"):
        replace(WIDER, encoder="4d")
    with pytest.raises(ValueError, match=r"trunks must be one of 'shared', 'separate', got 'two'"):
        replace(WIDER, trunks="two")
