"""The encoder's 2D warm-up (L_dn + L_s2d): gradients, a falling loss, exact resume."""

import numpy as np
import pytest

from rwref.config import get_preset
from rwref.img2occ.inputs import IGNORE
from rwref.img2occ.model import Img2Occ, ModelSpec
from rwref.img2occ.pretrain import (ENCODER_CHECKPOINT, WARMUP_PREFIXES, warmup_encoder,
                                    warmup_loss, warmup_params)
from rwref.img2occ.toy import toy_spec
from rwref.core.checkpoint import load_checkpoint
from rwref.nn.gradcheck import gradcheck


def _toy_targets(rng, spec, V, hf, wf):
    depth_fm = rng.uniform(1.5, 50.0, (V, hf, wf)) * (rng.random((V, hf, wf)) > 0.3)
    sem_fm = rng.integers(0, 17, (V, hf, wf))
    sem_fm[rng.random((V, hf, wf)) > 0.7] = IGNORE
    return depth_fm, sem_fm


def test_warmup_loss_gradcheck_every_entry():
    spec = toy_spec(feat_channels=2, vox_channels=2, mlp_hidden=2)
    rng = np.random.default_rng(3)
    model = Img2Occ(rng, spec, np.float64)
    V = spec.num_cameras
    H, W = spec.image_hw
    x = rng.standard_normal((V, 5, H, W))
    depth_fm, sem_fm = _toy_targets(rng, spec, V, H // 4, W // 4)
    weights = np.linspace(0.5, 2.0, 18)
    names = list(warmup_params(model))
    assert names and all(n.startswith(WARMUP_PREFIXES) for n in names)
    assert not any(n.startswith(("head.", "anchors.")) for n in names)

    def forward(**p):
        model.params.update(p)
        l_dn, l_s2d, grads = warmup_loss(model, x, depth_fm, sem_fm, weights)
        return np.float64(l_dn + l_s2d), grads

    def backward(dy, grads):
        return {"d" + k: float(dy) * v for k, v in grads.items()}

    start = {k: model.params[k].copy() for k in names}
    rep = gradcheck(forward, backward, start, wrt=names, tol="model")
    assert rep.passed, str(rep)
    assert all(abs(r.analytic) > 0 for r in rep.inputs)


@pytest.mark.slow
def test_warmup_lowers_the_loss_and_resumes_exactly(smoke_data, tmp_path):
    from rwref.data.dataset import TinyDataset
    preset = get_preset("smoke")
    train = TinyDataset(smoke_data, preset, "train")
    spec = ModelSpec.from_preset(preset)

    def fresh():
        return Img2Occ(np.random.default_rng(0), spec, np.float32)

    full_model = fresh()
    full = warmup_encoder(full_model, train, tmp_path / "a", 30, 5e-3, progress=False,
                          checkpoint_every=5)
    h = np.array(full["history"])
    assert len(h) == 30 and h[-5:].mean() < h[:5].mean() - 0.2, h
    # the head is not touched by the warm-up
    np.testing.assert_array_equal(full_model.params["head.out.W"], fresh().params["head.out.W"])

    # interrupted after 7 of 12 steps, then resumed: the same losses and parameters
    a = fresh()
    ref = warmup_encoder(a, train, tmp_path / "c", 12, 5e-3, progress=False)
    b = fresh()
    part = warmup_encoder(b, train, tmp_path / "d", 12, 5e-3, progress=False, stop_after=7)
    assert part["steps"] == 7
    b = fresh()                                   # a new process: the model starts fresh
    rest = warmup_encoder(b, train, tmp_path / "d", 12, 5e-3, progress=False)
    assert rest["steps"] == 12 and rest["history"] == ref["history"]
    for k in warmup_params(a):
        np.testing.assert_array_equal(a.params[k], b.params[k], err_msg=k)
    # a finished warm-up is loaded, not repeated
    c = fresh()
    done = warmup_encoder(c, train, tmp_path / "d", 12, 5e-3, progress=False)
    assert done["history"] == ref["history"]
    params, _, meta = load_checkpoint(tmp_path / "d" / ENCODER_CHECKPOINT)
    assert meta["step"] == 12
    for k in warmup_params(c):
        np.testing.assert_array_equal(c.params[k], params[k], err_msg=k)


def test_warmup_bad_input(tmp_path):
    spec = toy_spec(feat_channels=2, vox_channels=2, mlp_hidden=2)
    model = Img2Occ(np.random.default_rng(0), spec, np.float64)
    with pytest.raises(ValueError, match="encoder_steps must be >= 1"):
        warmup_encoder(model, [], tmp_path, 0, 1e-3, progress=False)
