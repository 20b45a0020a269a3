"""The whole tokenizer: end-to-end float64 gradchecks of all four variants, layout, merge, errors."""

from dataclasses import replace

import numpy as np
import pytest

from rwref.amvae.class_embedding import embed_fold_backward, tied_logits_backward
from rwref.amvae.grouped_vq import frozen_from_cache
from rwref.amvae.losses import lovasz_margin, recon_loss_backward
from rwref.amvae.model import SceneTokenizer, groups_to_passes, passes_to_groups
from rwref.amvae.tokenizer_config import TokenizerConfig
from rwref.amvae.variants import VARIANTS, get_variant, layout
from rwref.nn.gradcheck import assert_gradcheck_module

# 8 x 8 x 2 grid, 2 groups of D = 2, K = 4, two-wide trunk: ~700 parameters per variant.
SMALL = TokenizerConfig(grid=(8, 8, 2), embed_dim=2, channels=(2, 2), downsample=2, code_dim=2,
                        codebook_size=4, groups=2, beta=0.7, lambda_lovasz=0.5, norm_groups=2)
SEED = 19   # occupancy and parameters whose Lovász inputs keep >= 1e-4 from every kink


def _occ(seed=SEED):
    rng = np.random.default_rng(seed)
    occ = rng.integers(0, 18, size=(1, 8, 8, 2)).astype(np.uint8)
    occ[0, :4, :, 1] = 17                     # a block of air, as above the ground
    return occ


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_end_to_end_gradcheck_every_parameter(variant):
    """Every parameter of every variant, the Lovász term included (lambda1 = 0.5).

    The quantiser is replaced by its straight-through surrogate at the base point
    (grouped_vq.FrozenVQ), so the finite differences test exactly the hand-written
    backward: STE into the encoder, codebook and commitment terms, both tied tables.
    """
    model = SceneTokenizer(np.random.default_rng(SEED), SMALL, variant, dtype=np.float64)
    occ = _occ()
    _, cache = model.forward(occ)
    for logits, target in zip(cache.logits, cache.targets):
        assert lovasz_margin(logits.reshape(-1, logits.shape[-1]), target.reshape(-1)) > 1e-4
    assert_gradcheck_module(model, {"occ": occ, "frozen": frozen_from_cache(cache.vq)},
                            tol="model")


def test_tied_table_gets_input_and_output_gradients():
    model = SceneTokenizer(np.random.default_rng(0), SMALL, "vqvae", dtype=np.float64)
    _, cache = model.forward(_occ())
    _, grads = model.backward(1.0, cache)
    dlogits = recon_loss_backward(1.0, cache.recons[0]).dlogits.reshape(cache.logits[0].shape)
    head = tied_logits_backward(dlogits, cache.heads[0]).dtable
    assert np.abs(head).max() > 0 and np.abs(grads["embed.table"] - head).max() > 1e-3
    # the difference is the input-side scatter-add, i.e. what reaches the embedding
    # from the encoder: recompute it from the encoder's input gradient
    d, _ = model.dec.backward(tied_logits_backward(dlogits, cache.heads[0]).df,
                              cache.dec[0].trunk)
    from rwref.amvae.grouped_vq import grouped_vq_backward
    ds = grouped_vq_backward(d["ds"], 1.0, cache.vq).ds
    dx = model.enc.backward(ds, cache.enc[0].trunk)[0]["dx"]
    np.testing.assert_allclose(grads["embed.table"], head + embed_fold_backward(dx, cache.embeds[0]).dtable,
                               rtol=1e-12)


def test_layouts_keep_latent_size_fixed():
    for name, v in VARIANTS.items():
        passes = layout(v, 2)
        assert sum(len(p.codebooks) for p in passes) == 2           # G indices per cell
        model = SceneTokenizer(np.random.default_rng(0), SMALL, name)
        per_pass = model.params["enc.conv_out.W"].shape[0]
        assert per_pass * len(passes) == SMALL.groups * SMALL.code_dim  # G D channels per cell
    assert layout(get_variant("amvae"), 2)[0].codebooks == ("codebook_air",)
    assert layout(get_variant("separate_only"), 2)[0].codebooks == ("codebook_0", "codebook_1")
    assert set(layout(get_variant("airmask_only"), 2)[1].codebooks) == {"codebook"}
    with pytest.raises(ValueError, match="must be even"):
        layout(get_variant("amvae"), 3)


def test_pass_stacking_roundtrip(rng):
    s = rng.standard_normal((6, 4, 2, 3))          # P = 2 passes of B = 3
    g = passes_to_groups(s, 2)
    assert g.shape == (3, 8, 2, 3)
    assert np.array_equal(g[1, 4:], s[4])          # sample 1, second pass
    assert np.array_equal(groups_to_passes(g, 2), s)


def test_merge_and_tokens_consistent():
    model = SceneTokenizer(np.random.default_rng(1), SMALL, "amvae")
    occ = _occ()
    pred, idx = model.reconstruct(occ)
    assert pred.shape == occ.shape and pred.dtype == np.uint8 and idx.shape == (1, 2, 4, 4)
    assert np.array_equal(model.tokens(occ), idx)
    assert np.array_equal(model.decode_indices(idx), pred)   # tokens alone reproduce o^
    _, cache = model.forward(occ)
    air = np.argmax(cache.logits[0], -1) == 1
    nair = np.argmax(cache.logits[1], -1)
    assert np.array_equal(pred, np.where(air, 17, nair))   # Eq. 13
    assert model.group_codebooks().shape == (2, 4, 2)


@pytest.mark.parametrize("nair_target,steps", [("non_air", 60), ("all", 30)])
def test_loss_decreases_when_overfitting_one_grid(nair_target, steps):
    # The default reading scores the 18-way non-air head on the few non-air voxels only,
    # which takes longer to fit: 5.16 -> 3.11 in 60 steps (the earlier reading, every
    # voxel: 5.36 -> 2.99 in 30).
    from rwref.nn.optim import AdamW
    cfg = replace(SMALL, nair_target=nair_target)
    model = SceneTokenizer(np.random.default_rng(0), cfg, "amvae")
    opt = AdamW(model.params, lr=2e-2, weight_decay=0.0)
    occ = _occ()
    losses = []
    for _ in range(steps):
        loss, cache = model.forward(occ)
        opt.step(model.backward(1.0, cache)[1])
        losses.append(loss)
    assert losses[-1] < 0.65 * losses[0]


def test_bad_grids_are_named():
    model = SceneTokenizer(np.random.default_rng(0), SMALL, "vqvae")
    with pytest.raises(ValueError, match=r"grid shape \(8, 8, 3\) does not match .*\(8, 8, 2\)"):
        model.forward(np.zeros((1, 8, 8, 3), np.uint8))
    bad = _occ()
    bad[0, 1, 2, 1] = 18
    with pytest.raises(ValueError, match="label 18"):
        model.forward(bad)
    with pytest.raises(TypeError, match="integer"):
        model.forward(np.zeros((1, 8, 8, 2)))
    with pytest.raises(ValueError, match="unknown tokenizer variant"):
        SceneTokenizer(np.random.default_rng(0), SMALL, "vae2")
    with pytest.raises(ValueError, match="indices"):
        model.decode_indices(np.zeros((1, 2, 3, 3), np.int64))


# --- Eq. 14's two readings: non-air voxels only (the default), every voxel (earlier) ------
SMALL_NON_AIR = SMALL
SMALL_ALL = replace(SMALL, nair_target="all")


@pytest.mark.parametrize("variant", ["amvae", "airmask_only"])
def test_non_air_target_gradcheck_every_parameter(variant):
    model = SceneTokenizer(np.random.default_rng(SEED), SMALL_NON_AIR, variant, dtype=np.float64)
    occ = _occ()
    _, cache = model.forward(occ)
    rows = cache.loss_rows[1]
    logits = cache.logits[1].reshape(-1, 18)[rows]
    assert lovasz_margin(logits, cache.targets[1].reshape(-1)[rows]) > 1e-4
    assert_gradcheck_module(model, {"occ": occ, "frozen": frozen_from_cache(cache.vq)},
                            tol="model")


def test_non_air_target_scores_only_non_air_voxels():
    """Same parameters, two readings: the air head's loss is the same, the non-air head's
    is the recon loss of the non-air voxels alone, and air voxels get no gradient."""
    from rwref.amvae.losses import recon_loss_forward
    occ = _occ()
    assert SMALL.nair_target == "non_air"                  # the default
    pinned = SceneTokenizer(np.random.default_rng(3), SMALL_ALL, "amvae", dtype=np.float64)
    ablation = SceneTokenizer(np.random.default_rng(3), SMALL_NON_AIR, "amvae", dtype=np.float64)
    _, c_pin = pinned.forward(occ)
    _, c_abl = ablation.forward(occ)
    assert c_abl.terms["ce_air"] == c_pin.terms["ce_air"]
    keep = occ.reshape(-1) != 17
    assert 0 < keep.sum() < keep.size
    (_, ce, lov), _ = recon_loss_forward(c_pin.logits[1].reshape(-1, 18)[keep],
                                         occ.reshape(-1)[keep], SMALL.lambda_lovasz)
    assert c_abl.terms["ce_nair"] == pytest.approx(ce, rel=1e-12)
    assert c_abl.terms["lovasz_nair"] == pytest.approx(lov, rel=1e-12)
    assert c_abl.terms["ce_nair"] != pytest.approx(c_pin.terms["ce_nair"], rel=1e-3)
    # the merge ignores the (never scored) air logit of the non-air head
    pred, _ = ablation.reconstruct(occ)
    air = np.argmax(c_abl.logits[0], -1) == 1
    assert np.array_equal(pred, np.where(air, 17, np.argmax(c_abl.logits[1][..., :17], -1)))


def test_nair_target_is_checked_and_old_configs_load():
    with pytest.raises(ValueError, match="nair_target"):
        TokenizerConfig(grid=(8, 8, 2), nair_target="air")
    d = SMALL.to_meta()
    del d["nair_target"]                      # a checkpoint written before the switch
    assert TokenizerConfig.from_meta(d).nair_target == "all"
