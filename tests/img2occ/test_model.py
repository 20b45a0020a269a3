"""The whole Img2Occ model: rendered maps, pruning, bad inputs, end-to-end gradcheck."""

import numpy as np
import pytest
import importlib.util
import os

# Load this folder's conftest by path: `from conftest import` would pick up
# whichever test folder's conftest was imported first (order-dependent).
_spec = importlib.util.spec_from_file_location(
    "_img2occ_conftest", os.path.join(os.path.dirname(__file__), "conftest.py"))
_conftest = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_conftest)
GRADCHECK_SEED, toy_model = _conftest.GRADCHECK_SEED, _conftest.toy_model

from _every_parameter import gradcheck_every_parameter
from rwref.img2occ.anchors import FREE_CHANNEL
from rwref.img2occ.inputs import prepare_inputs, prepare_targets
from rwref.img2occ.model import ModelSpec
from rwref.img2occ.objective import Img2OccObjective
from rwref.img2occ.toy import make_toy_scene, toy_spec


def test_rendered_semantics_are_probabilities(toy):
    spec, model, inputs, targets = toy
    (vout, maps), _ = model.forward(inputs)
    assert maps.semantic.shape == (2, 16, 20, 18)
    np.testing.assert_allclose(maps.semantic.sum(-1), 1.0, atol=1e-12)
    assert (maps.semantic >= 0).all()
    # alpha is what is not background: the free channel is 1 - alpha plus the Gaussians' 0
    np.testing.assert_allclose(maps.semantic[..., FREE_CHANNEL], 1.0 - maps.alpha, atol=1e-12)
    assert vout.density_logit.shape == (6, 6, 2) and vout.sem_logits.shape == (17, 6, 6, 2)
    assert (maps.num_gaussians > 0).all()


def test_pruning_dead_gaussians_changes_nothing(toy):
    spec, model, inputs, targets = toy
    model.params["head.out.b"][0] = -6.5          # many opacities below 1/255
    obj = Img2OccObjective(model)
    (v1, m1), c1 = model.forward(inputs, prune=True)
    (v2, m2), c2 = model.forward(inputs, prune=False)
    assert m1.num_gaussians.sum() < m2.num_gaussians.sum()
    np.testing.assert_allclose(m1.semantic, m2.semantic, atol=1e-13)
    np.testing.assert_allclose(m1.depth, m2.depth, atol=1e-12)
    rng = np.random.default_rng(0)
    ds, dd = rng.standard_normal(m1.semantic.shape), rng.standard_normal(m1.depth.shape)
    g1, g2 = model.backward(ds, dd, c1), model.backward(ds, dd, c2)
    for k in g1:
        np.testing.assert_allclose(g1[k], g2[k], atol=1e-12, err_msg=k)
    assert obj.forward(inputs, targets)[0] > 0


def test_bad_inputs_have_clear_errors():
    spec = toy_spec()
    scene = make_toy_scene(np.random.default_rng(0), spec)
    with pytest.raises(ValueError, match="1 camera images, the model expects 2"):
        prepare_inputs(spec, scene.images[:1], scene.K[:1], scene.cam_to_ego[:1])
    with pytest.raises(ValueError, match="each image is 16x24x3"):
        prepare_inputs(spec, np.zeros((2, 16, 24, 3), np.uint8), scene.K, scene.cam_to_ego)
    with pytest.raises(ValueError, match="uint8"):
        prepare_inputs(spec, scene.images.astype(float), scene.K, scene.cam_to_ego)
    with pytest.raises(ValueError, match="2D labels are missing"):
        prepare_targets(spec, None, None, scene.K, scene.cam_to_ego)
    with pytest.raises(ValueError, match="sem2d"):
        prepare_targets(spec, scene.sem2d[:, :8], scene.depth2d, scene.K, scene.cam_to_ego)
    bad = scene.sem2d.copy()
    bad[0, 10, 5] = 17
    depth = scene.depth2d.copy()
    depth[0, 10, 5] = 3.0
    with pytest.raises(ValueError, match="not a LiDAR class"):
        prepare_targets(spec, bad, depth, scene.K, scene.cam_to_ego)


def test_labels_outside_the_grid_do_not_supervise():
    spec = toy_spec()
    scene = make_toy_scene(np.random.default_rng(0), spec)
    t = prepare_targets(spec, scene.sem2d, scene.depth2d, scene.K, scene.cam_to_ego)
    assert t.mask.sum() == ((scene.sem2d != 255) & (scene.depth2d > 0)).sum() > 0
    far = scene.depth2d * 10                     # the same pixels, 10x further: outside the grid
    t2 = prepare_targets(spec, scene.sem2d, far, scene.K, scene.cam_to_ego)
    assert t2.mask.sum() == 0


def test_model_spec_round_trip():
    spec = toy_spec()
    assert ModelSpec.from_meta(spec.to_meta()) == spec
    with pytest.raises(ValueError, match="lacks"):
        ModelSpec.from_meta({"feat_channels": 2})


@pytest.mark.slow
def test_end_to_end_gradcheck_on_every_parameter():
    """Both loss terms (Eq. 6-7) and the four auxiliary terms (depth distribution, metric
    depth, ray termination, 2D semantics), back through
    rendering (Eq. 1-5), anchors, head, lifting and encoder to every parameter, float64,
    every entry."""
    spec, model, inputs, targets = toy_model(GRADCHECK_SEED)
    gradcheck_every_parameter(model, inputs, targets)
