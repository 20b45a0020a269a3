"""The whole world model (Eq. 17-18): full float64 gradcheck, causality, parity, bad inputs."""

import numpy as np
import pytest

from rwref.nn.gradcheck import assert_gradcheck_module
from rwref.world.model import WorldModel, WorldModelSpec


@pytest.mark.slow
def test_full_model_gradcheck_every_parameter(rng, one_thread, make_model, make_inputs):
    """4x4 latent, T=4, dim 8, 2 heads, 2 scales, a command one-hot: every parameter entry
    and the displacement inputs against central differences."""
    model = make_model(rng, num_commands=3)
    idx, disp, cmd = make_inputs(rng, num_commands=3)
    report = assert_gradcheck_module(model, {"indices": idx, "prev_disp": disp, "command": cmd},
                                     tol="model")
    checked = {r.name for r in report.inputs}
    assert checked == set(model.params) | {"prev_disp"}


def test_three_scale_model_gradcheck_subset(rng, one_thread, make_model, make_inputs):
    """A 3-scale model (coarsest grid 1x1) on its coarse-path parameters (cheap enough to
    run without the JIT too); the full check above covers the 2-scale layout."""
    model = make_model(rng, num_scales=3, dim=4)
    idx, disp, _ = make_inputs(rng, H=4, W=3)
    names = [k for k in model.params if k.startswith(("down2", "up1", "scale2", "ego.agg"))]
    full = dict(model.params)
    # gradcheck_module checks every param it sees: give it a model view with only `names`
    # free (the others are held fixed inside the closure below).

    class View:
        params = {k: full[k] for k in names}

        def forward(self, indices, prev_disp):
            model.params.update(self.params)
            return model.forward(indices, prev_disp)

        def backward(self, dy, cache):
            d, g = model.backward(dy, cache)
            return d, {k: g[k] for k in names}

    assert_gradcheck_module(View(), {"indices": idx, "prev_disp": disp}, tol="model")
    assert model.forward(idx, disp)[0]["logits"].shape == (1, 4, 4, 3, 2, 5)


def test_grads_have_the_params_keys_and_shapes(rng, make_model, make_inputs):
    model = make_model(rng)
    idx, disp, _ = make_inputs(rng, B=2)
    out, cache = model.forward(idx, disp)
    assert out["logits"].shape == (2, 4, 4, 4, 2, 5) and out["disp"].shape == (2, 4, 2)
    d, g = model.backward({"logits": np.ones_like(out["logits"]), "disp": np.ones((2, 4, 2))},
                          cache)
    assert set(g) == set(model.params)
    for k in g:
        assert g[k].shape == model.params[k].shape, k
    assert d["dprev_disp"].shape == disp.shape


def test_causality_future_frames_do_not_change_the_past(rng, make_model, make_inputs):
    model = make_model(rng)
    idx, disp, _ = make_inputs(rng, B=2)
    out, _ = model.forward(idx, disp)
    for t in range(3):
        idx2, disp2 = idx.copy(), disp.copy()
        idx2[:, t + 1:] = (idx2[:, t + 1:] + 1) % 5
        disp2[:, t + 1:] += 3.0
        out2, _ = model.forward(idx2, disp2)
        np.testing.assert_allclose(out2["logits"][:, :t + 1], out["logits"][:, :t + 1], atol=1e-12)
        np.testing.assert_allclose(out2["disp"][:, :t + 1], out["disp"][:, :t + 1], atol=1e-12)
        assert not np.allclose(out2["logits"][:, t + 1:], out["logits"][:, t + 1:])


def test_causality_of_gradients(rng, make_model, make_inputs):
    """A loss on frame 1 only sends no gradient to frames 2, 3 of the displacement input."""
    model = make_model(rng)
    idx, disp, _ = make_inputs(rng)
    out, cache = model.forward(idx, disp)
    dl = np.zeros_like(out["logits"])
    dl[:, 1] = rng.standard_normal(dl[:, 1].shape)
    dd = np.zeros_like(out["disp"])
    dd[:, 1] = 1.0
    d, _ = model.backward({"logits": dl, "disp": dd}, cache)
    assert np.all(d["dprev_disp"][:, 2:] == 0) and np.any(d["dprev_disp"][:, :2] != 0)


def test_samples_of_a_batch_are_independent(rng, make_model, make_inputs):
    model = make_model(rng)
    idx, disp, _ = make_inputs(rng, B=3)
    out, _ = model.forward(idx, disp)
    one, _ = model.forward(idx[1:2], disp[1:2])
    np.testing.assert_allclose(one["logits"][0], out["logits"][1], atol=1e-12)


def test_numba_and_numpy_kernels_agree_on_the_model(rng, make_model, make_inputs):
    a = make_model(np.random.default_rng(7))
    b = make_model(np.random.default_rng(7), kernel="numpy")
    idx, disp, _ = make_inputs(rng, B=2)
    (oa, ca), (ob, cb) = a.forward(idx, disp), b.forward(idx, disp)
    np.testing.assert_allclose(oa["logits"], ob["logits"], rtol=1e-11, atol=1e-12)
    dy = {"logits": rng.standard_normal(oa["logits"].shape), "disp": rng.standard_normal((2, 4, 2))}
    (_, ga), (_, gb) = a.backward(dy, ca), b.backward(dy, cb)
    for k in ga:
        np.testing.assert_allclose(ga[k], gb[k], rtol=1e-9, atol=1e-11)


def test_ego_decoder_starts_near_constant_velocity(rng, make_model, make_inputs):
    model = make_model(rng)
    idx, disp, _ = make_inputs(rng)
    model.params["ego.fc2.W"][...] = 0
    model.params["ego.fc2.b"][...] = 0
    out, _ = model.forward(idx, disp)
    np.testing.assert_allclose(out["disp"], disp, atol=1e-14)


def test_float32_model_runs_in_float32(rng, make_inputs):
    cb = rng.standard_normal((2, 5, 3)).astype(np.float32)
    model = WorldModel(rng, cb, WorldModelSpec(dim=8, heads=2, blocks_per_scale=1, max_frames=4))
    idx, disp, _ = make_inputs(rng)
    out, cache = model.forward(idx, disp.astype(np.float32))
    assert out["logits"].dtype == np.float32 and out["disp"].dtype == np.float32
    _, g = model.backward({"logits": np.ones_like(out["logits"]), "disp": np.ones_like(out["disp"])},
                          cache)
    assert all(v.dtype == np.float32 for v in g.values())


def test_bad_inputs(rng, make_model, make_inputs):
    model = make_model(rng)
    idx, disp, _ = make_inputs(rng)
    with pytest.raises(ValueError, match="indices"):          # index K is outside [0, K)
        model.forward(np.where(idx == 0, 5, idx), disp)
    with pytest.raises(ValueError, match="indices"):          # wrong G
        model.forward(idx[:, :, :1], disp)
    with pytest.raises(ValueError, match="max_frames|handles"):  # T > max_frames
        model.forward(np.concatenate([idx, idx], 1), np.concatenate([disp, disp], 1))
    with pytest.raises(ValueError, match="prev_disp"):
        model.forward(idx, disp[:, :3])
    with pytest.raises(ValueError, match="non-finite"):
        model.forward(idx, np.full_like(disp, np.nan))
    with pytest.raises(TypeError, match="indices"):
        model.forward(idx.astype(np.float64), disp)
    with pytest.raises(ValueError, match="codebooks"):
        WorldModel(rng, np.zeros((2, 5)), WorldModelSpec())
