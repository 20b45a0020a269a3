"""Tests for rwref.nn.optim (AdamW, cosine schedule with warm-up, gradient clipping)."""

import math

import numpy as np
import pytest

from rwref.nn.optim import AdamW, CosineSchedule, clip_grad_norm


def test_two_adamw_steps_against_hand_computation():
    lr, wd, b1, b2, eps = 0.1, 0.01, 0.9, 0.999, 1e-8
    params = {"w": np.array([1.0])}
    opt = AdamW(params, lr=lr, betas=(b1, b2), eps=eps, weight_decay=wd)
    # Step 1, g = 0.5: decay first, then m = 0.05, v = 0.00025, m^ = 0.5, v^ = 0.25.
    opt.step({"w": np.array([0.5])})
    w1 = 1.0 * (1 - lr * wd) - lr * 0.5 / (math.sqrt(0.25) + eps)
    assert params["w"][0] == pytest.approx(w1, abs=1e-15)
    assert w1 == pytest.approx(0.899, abs=1e-7)
    # Step 2, g = -0.25: m = 0.9*0.05 - 0.025 = 0.02, v = 0.999*0.00025 + 0.001*0.0625,
    # bias corrections 1 - 0.9^2 = 0.19 and 1 - 0.999^2 = 0.001999.
    opt.step({"w": np.array([-0.25])})
    m2, v2 = 0.02, 0.999 * 0.00025 + 0.001 * 0.0625
    w2 = w1 * (1 - lr * wd) - lr * (m2 / 0.19) / (math.sqrt(v2 / 0.001999) + eps)
    assert params["w"][0] == pytest.approx(w2, abs=1e-15)
    # Without bias correction the second step would be lr * 0.02 / sqrt(v2) ~ 0.113, not ~0.027.
    assert abs((w1 * (1 - lr * wd) - params["w"][0]) - 0.1 * 0.02 / math.sqrt(v2)) > 0.05
    assert int(opt.t) == 2


def test_weight_decay_is_decoupled():
    w0 = np.array([2.0, -1.0, 0.5])
    params = {"w": w0.copy()}
    opt = AdamW(params, lr=0.1, weight_decay=0.2)
    opt.step({"w": np.zeros(3)})
    # A zero gradient still shrinks the weights by lr * wd * w (Adam + L2 would move by ~lr).
    assert np.allclose(params["w"], w0 * (1 - 0.1 * 0.2), atol=1e-15)


def test_decay_filter_and_in_place_update():
    b = np.array([1.0, 1.0])
    params = {"W": np.ones((2, 2)), "b": b}
    opt = AdamW(params, lr=0.1, weight_decay=0.5, decay=lambda name: name != "b")
    opt.step({"W": np.zeros((2, 2)), "b": np.zeros(2)})
    assert np.all(params["b"] == 1.0) and np.allclose(params["W"], 0.95)
    assert params["b"] is b                                   # the same array, updated in place


def test_step_rejects_bad_grads_without_touching_params():
    params = {"a": np.ones(2), "b": np.ones(3)}
    opt = AdamW(params, lr=0.1)
    with pytest.raises(ValueError, match=r"missing keys \['b'\]"):
        opt.step({"a": np.ones(2)})
    with pytest.raises(ValueError, match="grad 'b' has shape"):
        opt.step({"a": np.ones(2), "b": np.ones(2)})
    with pytest.raises(ValueError, match="grad 'b'.*non-finite"):
        opt.step({"a": np.ones(2), "b": np.array([1.0, np.nan, 1.0])})
    assert np.all(params["a"] == 1.0) and int(opt.t) == 0


def test_state_dict_round_trip_continues_identically(rng):
    p1 = {"x": rng.standard_normal((3, 2)), "y": rng.standard_normal(4)}
    p2 = {k: v.copy() for k, v in p1.items()}
    o1, o2 = AdamW(p1, lr=0.05), AdamW(p2, lr=0.05)
    grads = [{k: rng.standard_normal(v.shape) for k, v in p1.items()} for _ in range(4)]
    for g in grads[:2]:
        o1.step({k: v.copy() for k, v in g.items()})
    state = o1.state_dict()
    assert sorted(state) == ["adamw.m.x", "adamw.m.y", "adamw.step", "adamw.v.x", "adamw.v.y"]
    for k in p1:
        p2[k][...] = p1[k]
    o2.load_state_dict(state)
    for g in grads[2:]:
        o1.step({k: v.copy() for k, v in g.items()})
        o2.step({k: v.copy() for k, v in g.items()})
    for k in p1:
        assert np.array_equal(p1[k], p2[k])
    with pytest.raises(ValueError, match="adamw.m.x has shape"):
        bad = dict(state)
        bad["adamw.m.x"] = np.zeros(3)
        o2.load_state_dict(bad)
    with pytest.raises(ValueError, match="missing keys"):
        o2.load_state_dict({"adamw.step": np.array(1)})


def test_cosine_schedule_endpoints_and_shape():
    s = CosineSchedule(peak_lr=1e-3, total_steps=100, warmup_steps=10, warmup_start_lr=1e-5,
                       min_lr=1e-6)
    assert s.lr_at(0) == pytest.approx(1e-5, abs=1e-18)
    assert s.lr_at(5) == pytest.approx(1e-5 + 0.5 * (1e-3 - 1e-5), abs=1e-18)
    assert s.lr_at(10) == pytest.approx(1e-3, abs=1e-18)
    assert s.lr_at(55) == pytest.approx(1e-6 + 0.5 * (1e-3 - 1e-6), abs=1e-15)   # half-way: mean
    assert s.lr_at(100) == pytest.approx(1e-6, abs=1e-18)
    assert s.lr_at(1000) == 1e-6
    lrs = [s.lr_at(i) for i in range(10, 101)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))        # monotone decay after warm-up
    assert CosineSchedule(0.1, 10).lr_at(0) == 0.1           # no warm-up: start at the peak
    with pytest.raises(ValueError, match="step must be >= 0"):
        s.lr_at(-1)
    with pytest.raises(ValueError, match="warmup_steps"):
        CosineSchedule(0.1, 10, warmup_steps=10)


def test_clip_grad_norm():
    grads = {"a": np.array([3.0]), "b": np.array([[4.0]])}
    total = clip_grad_norm(grads, 1.0)
    assert total == pytest.approx(5.0, abs=1e-15)
    scale = 1.0 / (5.0 + 1e-6)
    assert grads["a"][0] == pytest.approx(3 * scale, abs=1e-15)
    assert grads["b"][0, 0] == pytest.approx(4 * scale, abs=1e-15)
    # The *global* norm: each grad alone (3, 4) is below 4.5, so a per-tensor clip would
    # leave both alone; the global norm 5 is above it, so both shrink by the same factor.
    g2 = {"a": np.array([3.0]), "b": np.array([4.0])}
    clip_grad_norm(g2, 4.5)
    assert g2["a"][0] == pytest.approx(3 * 4.5 / (5 + 1e-6), abs=1e-15)
    assert g2["b"][0] == pytest.approx(4 * 4.5 / (5 + 1e-6), abs=1e-15)
    small = {"a": np.array([0.3]), "b": np.array([0.4])}
    assert clip_grad_norm(small, 1.0) == pytest.approx(0.5, abs=1e-15)
    assert small["a"][0] == 0.3 and small["b"][0] == 0.4     # below max_norm: untouched
    with pytest.raises(ValueError, match="grad 'a'"):
        clip_grad_norm({"a": np.array([np.inf])}, 1.0)


def test_one_weight_decay_rule_for_every_stage():
    from rwref.nn.optim import decays_weight
    for name in ("W", "enc.res0.conv1.W", "scale0.block1.attn.qkv.W", "enc.attn.attn.Wq",
                 "dec.attn.attn.Wo"):
        assert decays_weight(name), name
    for name in ("head.b", "embed.table", "ln1.gamma", "ln1.beta", "time", "codebook_air.table",
                 "ego.time", "pre1.norm.gamma", "opacity.bias", "Wfoo.b"):
        assert not decays_weight(name), name
