"""The reference cases added for issue 21 (item 2): each runs, is deterministic, follows
the v2 key scheme, has gradients that match central differences of its forward, keeps
its margins, and its float32 rerun meets the case's own float32 tolerances."""

import importlib

import numba
import numpy as np
import pytest

from rwref.reference.compare import diff_arrays
from rwref.reference.registry import all_cases, key_kind, match_tolerance

MODULES = {
    "cases_render": ("render_smoke", "projection_antialiased"),
    "cases_tokenizer_ops": ("vq_quantizer", "air_mask_split_merge"),
    "cases_world_ops": ("temporal_attention_block", "attention_kernel_masked", "world_loss"),
    "cases_img2occ_eq7": ("img2occ_eq7",),
    "cases_img2occ_multiframe": ("img2occ_multiframe", "img2occ_multiframe_md"),
    "cases_stereo": ("stereo_cost",),
}
NAMES = [n for names in MODULES.values() for n in names]
NOT_A_PAPER_EQUATION = {"stereo_cost"}
_RUNS: dict = {}


def _module(name):
    mod = next(m for m, names in MODULES.items() if name in names)
    return importlib.import_module(f"rwref.reference.{mod}")


def _case(name):
    return all_cases()[name]


def _arrays(name):
    if name not in _RUNS:
        _RUNS[name] = _case(name).run()
    return _RUNS[name]


@pytest.fixture(autouse=True)
def _one_thread():
    old = numba.get_num_threads()
    numba.set_num_threads(1)           # tiny problems: threads only add overhead
    yield
    numba.set_num_threads(old)


@pytest.mark.parametrize("name", NAMES)
def test_case_runs_and_is_deterministic(name):
    a, b = _arrays(name), _case(name).run()
    assert list(a) == list(b)
    for k in a:
        assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k], equal_nan=True), k
    # the RERUN hook is the case itself (so its float32 run below is the case's ops)
    again = _module(name).RERUN[name](a, np.float64)
    assert list(again) == list(a)
    for k in a:
        assert np.array_equal(np.asarray(again[k]), a[k]), k


@pytest.mark.parametrize("name", NAMES)
def test_keys_follow_the_v2_scheme(name):
    a, case = _arrays(name), _case(name)
    kinds = {key_kind(k) for k in a}
    assert {"input", "output", "intermediate"} <= kinds
    numbers = sorted(int(k.split(".")[1]) for k in a if key_kind(k) == "intermediate")
    assert numbers == list(range(1, len(numbers) + 1))
    for k, v in a.items():
        assert isinstance(v, np.ndarray) and v.dtype == np.float64, (k, v.dtype)
        assert np.isfinite(v).all(), k
        kind = key_kind(k)
        if kind.startswith("grad."):
            base = kind.split(".")[1] + k[len(kind):]
            assert a[base].shape == v.shape, k
    has_grads = any(key_kind(k).startswith("grad.") for k in a)
    assert has_grads == (name in _module(name).FORWARD)
    if has_grads:
        assert any(key_kind(k) == "cotangent" for k in a)
    # stereo_cost is BEVStereo4D's op, which the paper names but does not write out
    assert (case.eqs or name in NOT_A_PAPER_EQUATION) and case.description
    assert "*" in case.float32


def _loss(forward, a):
    """L = sum_k <output.k, cotangent.k> for the outputs the cotangents pair with."""
    outs = forward(a)
    return sum(float(np.sum(np.asarray(outs[k]) * a[f"cotangent.{k}"])) for k in outs)


@pytest.mark.parametrize("name", [n for n in NAMES if n != "air_mask_split_merge"])
def test_gradients_match_central_differences(name):
    a = _arrays(name)
    forward = _module(name).FORWARD[name]
    outs = forward(a)
    assert set(outs) == {k[len("cotangent."):] for k in a if k.startswith("cotangent.")}
    rng = np.random.default_rng(0)
    eps = 1e-5
    n_checked = 0
    for key in (k for k in a if key_kind(k).startswith("grad.")):
        base = key_kind(key).split(".")[1] + key[len(key_kind(key)):]
        g = a[key]
        scale = np.abs(g).max()
        if scale == 0:       # e.g. img2occ_eq7's sem2d head, unused by Eq. 7
            continue
        picks = {int(np.argmax(np.abs(g)))}
        picks |= set(rng.choice(g.size, min(3, g.size), replace=False).tolist())
        for flat in picks:
            idx = np.unravel_index(flat, g.shape)
            trial = dict(a)
            x = a[base].copy()
            trial[base] = x
            x[idx] += eps
            lp = _loss(forward, trial)
            x[idx] -= 2 * eps
            lm = _loss(forward, trial)
            fd = (lp - lm) / (2 * eps)
            tol = 1e-5 * max(abs(fd), abs(g[idx]), 1e-2 * scale)
            assert abs(fd - g[idx]) <= tol, (key, idx, g[idx], fd)
            n_checked += 1
    assert n_checked >= 4


def test_render_smoke_margins():
    from rwref.reference.cases_render import _scene_margins, pair_margins
    a = _arrays("render_smoke")
    scene = {k: a[f"input.{k}"] for k in ("means", "quats", "scales", "opacities", "colors",
                                          "background")}
    mg = _scene_margins(scene)
    assert mg["ok"], mg
    assert min(mg["skip"], mg["stop"], mg["depth"], mg["radius"]) >= 1e-3
    assert mg["n_stopped"] > 0 and mg["n_clamped"] == 0 and mg["kept"] == [8, 7]
    # the brute force the margins come from reproduces the compositor's T_final
    for v in range(2):
        p = {n: a[k] for k in a for n in ("means2d", "conics", "depths", "radii")
             if k.endswith(f"cam{v}.{n}")}
        T = pair_margins(p["means2d"], p["conics"], a["input.opacities"], p["depths"],
                         p["radii"].astype(np.int32), 24, 20)["T_final"]
        T_case = next(a[k] for k in a if k.endswith(f"cam{v}.T_final"))
        np.testing.assert_allclose(T.reshape(20, 24), T_case, rtol=1e-12, atol=1e-14)
    # Gaussian 7 is culled in camera 1 and gets its gradient from camera 0 alone
    assert not a["intermediate.09.cam1.radii"][7].any() and a["intermediate.04.cam0.radii"][7].all()


def test_render_smoke_numba_backend_agrees():
    from rwref.splat.render import render
    a = _arrays("render_smoke")
    out, _ = render(*(a[f"input.{k}"] for k in ("means", "quats", "scales", "opacities",
                                                "colors", "viewmats", "Ks")),
                    24, 20, a["input.background"], backend="numba")
    for k in ("semantic", "depth", "alpha"):
        np.testing.assert_allclose(getattr(out, k), a[f"output.{k}"], rtol=0, atol=1e-12)


def test_projection_antialiased_margins():
    from rwref.reference.cases_render import projection_margins
    a = _arrays("projection_antialiased")
    args = [a[f"input.{k}"] for k in ("means", "quats", "scales", "viewmat", "K")] + [64, 48]
    mg = projection_margins(*args)
    assert mg["radius"] >= 1e-3 and mg["cut"] >= 0.05 and mg["clamp"] >= 1e-2, mg
    kept = a["output.radii"][:, 0] > 0
    assert kept.sum() == 5 and not kept[5]                     # the one behind the camera
    det = np.linalg.det(a["intermediate.06.covars2d"][kept])   # sqrt(max(0, .)) away from 0
    assert det.min() > 1e-2 and (a["output.compensation"][kept] < 1).all()


def test_vq_quantizer_margin_and_spec():
    from rwref.amvae.grouped_vq import split_groups
    from rwref.reference.cases_tokenizer_ops import BOOKS, argmin_margin
    a = _arrays("vq_quantizer")
    books = [a[f"param.{n}"] for n in BOOKS]
    assert argmin_margin(split_groups(a["input.s"], 2), books) >= 0.05
    v, q, beta = a["intermediate.01.v"], a["intermediate.04.q_grouped"], float(a["input.beta"])
    per_group = ((v - q) ** 2).mean(axis=(0, 2, 3, 4))          # mean over M D, per group
    np.testing.assert_allclose(a["output.loss"], (1 + beta) * per_group.sum())
    # ds = dq + beta 2 (s - q) / (M D), M D = 36 entries per group
    ds = a["cotangent.q"] + beta * 2 * (a["input.s"] - a["output.q"]) / 36
    np.testing.assert_allclose(a["grad.input.s"], ds, rtol=1e-13)
    used = np.unique(a["output.indices"][:, 0])
    unused = np.setdiff1d(np.arange(5), used).astype(int)
    assert unused.size and not a["grad.param.codebook_air"][unused].any()


def test_air_mask_split_merge_margins_and_readings():
    from rwref.reference.cases_tokenizer_ops import argmax_margin
    a = _arrays("air_mask_split_merge")
    air, nair = a["input.air_logits"], a["input.nair_logits"]
    assert min(argmax_margin(air), argmax_margin(nair), argmax_margin(nair[..., :17])) >= 0.1
    merged, merged_all = a["output.merged"], a["output.merged_nair_all"]
    differ = merged != merged_all
    assert differ.sum() >= 2 and (merged_all[differ] == 17).all()
    assert (merged[a["intermediate.04.air_mask"] == 1] == 17).all()
    assert (merged[a["intermediate.04.air_mask"] == 0] < 17).all()   # default: 0..16 only
    occ = a["input.occ"]
    np.testing.assert_array_equal(a["intermediate.02.o_air"], (occ == 17).astype(float))
    np.testing.assert_array_equal(a["intermediate.03.o_nair"], occ)


@pytest.mark.parametrize("name", ["temporal_attention_block", "attention_kernel_masked"])
def test_attention_is_causal_and_normalised(name):
    a = _arrays(name)
    P = next(a[k] for k in a if k.endswith(".P"))
    T = P.shape[-1]
    assert not P[..., np.triu_indices(T, 1)[0], np.triu_indices(T, 1)[1]].any()
    np.testing.assert_allclose(P.sum(-1), 1.0, rtol=1e-13)
    assert P[..., np.tril_indices(T)[0], np.tril_indices(T)[1]].min() > 0


def test_world_loss_margin_and_reduction():
    a = _arrays("world_loss")
    keep = a["intermediate.02.keep"] > 0
    assert a["intermediate.03.distance"].min() >= 0.1 and (~keep).sum() == 1
    lam = float(a["input.lambda_ego"])
    ego = a["intermediate.03.distance"][keep].mean()
    np.testing.assert_allclose(a["output.loss"], a["output.loss_per_group"].sum() + lam * ego,
                               rtol=1e-13)
    assert not a["grad.input.disp"][~keep].any()


def test_img2occ_eq7_margins_and_loss():
    from rwref.reference.cases_img2occ_eq7 import eq7_margins, toy_model_turned
    _, model, inputs, targets, _ = toy_model_turned()
    mg = eq7_margins(model, inputs, targets)
    assert min(mg.values()) >= 1e-3, mg
    a = _arrays("img2occ_eq7")
    np.testing.assert_allclose(a["output.loss"], a["output.loss_sem"] + a["output.loss_dep"],
                               rtol=1e-14)
    assert not a["grad.param.sem2d.W"].any() and not a["grad.param.sem2d.b"].any()
    zero = [k for k in a if k.startswith("grad.param.") and not k.startswith("grad.param.sem2d")
            and not a[k].any()]
    assert not zero, zero


@pytest.mark.parametrize("name", NAMES)
def test_float32_run_meets_the_case_tolerances(name):
    a, case = _arrays(name), _case(name)
    b = _module(name).RERUN[name](a, np.float32)
    globs = dict(case.float32)
    default = globs.pop("*")
    checked = 0
    for k in a:
        if key_kind(k) in ("input", "param", "cotangent"):
            continue
        d = diff_arrays(k, a[k], np.asarray(b[k]), *match_tolerance(k, globs, default))
        assert d.ok, d.line()
        checked += 1
    assert checked > 0
    # the run really is float32 where the ops keep the dtype (the air mask's are integers)
    if name != "air_mask_split_merge":
        assert any(np.asarray(b[k]).dtype == np.float32 for k in b
                   if key_kind(k) in ("intermediate", "output", "grad.input", "grad.param"))


def test_stereo_cost_margin_and_conventions():
    from rwref.reference.cases_stereo import H, W, validity_margin
    a = _arrays("stereo_cost")
    coords, valid = a["intermediate.01.coords"], a["intermediate.02.valid"] > 0.5
    assert validity_margin(coords, coords[..., 0] > -1) > 0.09
    assert 0.5 < valid.mean() < 0.95                   # the warp leaves and enters the map
    u, v = coords[..., 0], coords[..., 1]
    assert np.array_equal(valid, (u >= 0.5) & (u <= W - 0.5) & (v >= 0.5) & (v <= H - 0.5))
    # invalid samples cost 0; a valid one is the channel mean of f_cur times the warped f_prev
    cost, f_cur = a["output.cost"], a["input.feat_cur"]
    assert (cost[~valid] == 0).all()
    vv, d, i, j = np.argwhere(valid)[7]
    warped = a["intermediate.03.warped"][vv, d, i * W + j]
    assert np.isclose(cost[vv, d, i, j], (f_cur[vv, :, i, j] * warped).mean(), rtol=1e-12)


def test_img2occ_multiframe_md_adds_the_pooled_relative_depth_error():
    """loss = (the same scene's Eq. 6-7) + mu mean_p |D_p - d_p| / d_p over both cameras'
    supervising pixels, pooled (by hand from the stored per-camera depths), and every
    supervising pixel keeps its margin from L_md's kink."""
    from rwref.reference.cases_img2occ_multiframe import MIN_MARGIN, RERUN, metric_depth_margin
    a = _arrays("img2occ_multiframe_md")
    mu = float(a["input.metric_depth_weight"])
    assert mu == 0.6 and metric_depth_margin(a) >= MIN_MARGIN
    m = a["input.mask"] > 0.5
    depth = np.stack([a["intermediate.03.cam0.depth"], a["intermediate.06.cam1.depth"]])
    by_hand = np.mean(np.abs(depth[m] - a["input.depth"][m]) / a["input.depth"][m])
    assert np.isclose(a["output.loss_md"], by_hand, rtol=1e-12)
    plain = RERUN["img2occ_multiframe"]({k: v for k, v in a.items()
                                         if k != "input.metric_depth_weight"}, np.float64)
    assert np.isclose(a["output.loss"], plain["output.loss"] + mu * by_hand, rtol=1e-12)
    assert a["output.loss_sem"] == plain["output.loss_sem"]
