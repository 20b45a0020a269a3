"""The stereo Img2Occ (``ModelSpec.stereo``, ``stereo_head.py``, ``previous_frame.py``):
gradchecks, equality with the monocular model at initialisation, hand cases of the cost
in the depth head, the two backends, bad input, old checkpoints and the CLI flag."""

import dataclasses
import importlib.util
import os

import numpy as np
import pytest

# Load this folder's conftest by path (see test_model.py).
_spec = importlib.util.spec_from_file_location(
    "_img2occ_conftest", os.path.join(os.path.dirname(__file__), "conftest.py"))
_conftest = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_conftest)
GRADCHECK_SEED, toy_model = _conftest.GRADCHECK_SEED, _conftest.toy_model

from _every_parameter import gradcheck_every_parameter
from _rigid import rigid
from rwref.core.checkpoint import save_checkpoint
from rwref.img2occ.encoder import STRIDE
from rwref.img2occ.lifting import DepthBins
from rwref.img2occ.model import Img2Occ, ModelSpec
from rwref.img2occ.objective import Img2OccObjective
from rwref.img2occ.previous_frame import (camera_motion, previous_index, sample_inputs,
                                          with_previous_frame)
from rwref.img2occ.run_files import load_img2occ
from rwref.img2occ.stereo_cost import stereo_cost_forward, stereo_warp_coords
from rwref.img2occ.stereo_head import StereoDepthHead, feature_intrinsics
from rwref.img2occ.toy import toy_inputs, toy_previous_frame, toy_rig, toy_spec
from rwref.nn.gradcheck import gradcheck_module


def _stereo(spec):
    return dataclasses.replace(spec, stereo=True)


def _stereo_toy(seed=GRADCHECK_SEED, weights=True, spec=None):
    """(spec, model, inputs, targets) of the toy stereo model in float64: toy_model's scene
    and parameters, the previous keyframe of ``toy_previous_frame`` (the ring turned by 6
    degrees) and, with ``weights``, random stereo.W, stereo.b (N(0, 0.5); this draw keeps the
    gradcheck's margins, asserted there)."""
    spec = _stereo(spec or toy_model(seed)[0])
    spec, model, inputs, targets = toy_model(seed, spec)
    if weights:
        r = np.random.default_rng([7, 1])
        for k in ("stereo.W", "stereo.b"):
            model.params[k][...] = r.normal(0, 0.5, model.params[k].shape)
    return spec, model, inputs._replace(previous=toy_previous_frame(seed, spec)), targets


def _frozen(model, inputs):
    """The inputs with the previous keyframe's features computed once (a constant)."""
    feats, _ = model.previous_features(inputs)
    return inputs._replace(previous=inputs.previous._replace(features=feats))


def _cotangents(maps, seed=0):
    r = np.random.default_rng(seed)
    return r.standard_normal(maps.semantic.shape), r.standard_normal(maps.depth.shape)


# ----------------------------------------------------------------------- (a) gradchecks
@pytest.mark.slow
def test_stereo_model_gradcheck_on_every_parameter():
    """test_model.py's end-to-end gradcheck with the stereo head in play: every entry of
    every parameter (stereo.W, stereo.b and the encoder, which the cost reaches through the
    current features), float64. The previous keyframe's features are computed once and held
    fixed: that is the stop-gradient's definition (a finite difference of the encoder's
    parameters would otherwise move them too)."""
    spec, model, inputs, targets = _stereo_toy()
    inputs = _frozen(model, inputs)

    def the_warp_leaves_and_enters_the_images(values, maps, cache):
        valid = cache.model.volume.stereo.cost_values != 0
        assert 0.2 < valid.mean() < 0.9
    gradcheck_every_parameter(model, inputs, targets, the_warp_leaves_and_enters_the_images)


def _head_case(rng, V=2, C=3, Hf=4, Wf=5, D=4):
    K = feature_intrinsics(np.tile([[22.0, 0, 10.2], [0, 21.0, 7.4], [0, 0, 1]], (V, 1, 1)))
    T = np.stack([rigid(rng.normal(0, 0.05, 3), rng.normal(0, 0.4, 3)) for _ in range(V)])
    return {"feat_cur": rng.standard_normal((V, C, Hf, Wf)),
            "feat_prev": rng.standard_normal((V, C, Hf, Wf)), "K_feat": K, "T_prev_from_cur": T,
            "depths": np.array([1.3, 2.0, 3.7, 8.0])[:D],
            "mono_logits": rng.standard_normal((V, D, Hf, Wf))}


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_stereo_head_gradcheck_through_the_current_features(rng, backend):
    # the current-frame path: l = l_mono + conv(cost(f, f')) in f, l_mono, W and b
    head = StereoDepthHead(4, np.float64)
    head.params["W"][...] = rng.standard_normal(head.params["W"].shape)
    head.params["b"][...] = rng.standard_normal(4)
    inputs = _head_case(rng)
    rep = gradcheck_module(head, {**inputs, "backend": backend},
                           wrt_inputs=["feat_cur", "mono_logits"], rng=rng)
    assert rep.passed, str(rep)
    _, cache = head.forward(**inputs, backend=backend)
    d, _ = head.backward(np.ones((2, 4, 4, 5)), cache)
    assert set(d) == {"dfeat_cur", "dmono_logits"}          # nothing for feat_prev
    assert np.abs(d["dfeat_cur"]).max() > 0


def test_previous_features_are_a_constant():
    # the encoder on x_prev inside the model, or its features handed in: the same bits,
    # outputs and gradients (the previous frame's encoder pass adds no gradient)
    spec, model, inputs, targets = _stereo_toy()
    (v1, m1), c1 = model.forward(inputs)
    (v2, m2), c2 = model.forward(_frozen(model, inputs))
    for a, b in zip(v1 + m1[:4], v2 + m2[:4]):
        np.testing.assert_array_equal(a, b)
    ds, dd = _cotangents(m1)
    g1, g2 = model.backward(ds, dd, c1), model.backward(ds, dd, c2)
    assert set(g1) == set(model.params)
    for k in g1:
        np.testing.assert_array_equal(g1[k], g2[k], err_msg=k)


# ------------------------------------------------------- (b) zero conv = monocular, bitwise
def test_zero_stereo_conv_is_the_monocular_model_bitwise():
    spec, mono, inputs, targets = toy_model(GRADCHECK_SEED)
    _, stereo, s_inputs, _ = _stereo_toy(weights=False)
    # the same parameters for the same seed: the stereo head draws nothing and starts at 0
    assert set(stereo.params) - set(mono.params) == {"stereo.W", "stereo.b"}
    for k in mono.params:
        np.testing.assert_array_equal(mono.params[k], stereo.params[k], err_msg=k)
    assert not stereo.params["stereo.W"].any() and not stereo.params["stereo.b"].any()
    fresh = Img2Occ(np.random.default_rng(3), _stereo(spec))
    ref = Img2Occ(np.random.default_rng(3), spec)
    for k in ref.params:
        np.testing.assert_array_equal(ref.params[k], fresh.params[k], err_msg=k)
    assert not fresh.params["stereo.W"].any() and not fresh.params["stereo.b"].any()
    (v1, m1), c1 = mono.forward(inputs)
    (v2, m2), c2 = stereo.forward(s_inputs)
    for name, a, b in zip(v1._fields + m1._fields[:4], v1 + m1[:4], v2 + m2[:4]):
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert (c2.volume.stereo.cost_values != 0).any()        # a cost was computed, W = 0 hid it
    ds, dd = _cotangents(m1)
    obj_m = Img2OccObjective(mono, depth_net_weight=0.6)
    obj_s = Img2OccObjective(stereo, depth_net_weight=0.6)
    l1, oc1 = obj_m.forward(inputs, targets)
    l2, oc2 = obj_s.forward(s_inputs, targets)
    assert l1 == l2
    g1, g2 = obj_m.backward(1.0, oc1)[1], obj_s.backward(1.0, oc2)[1]
    for k in g1:
        np.testing.assert_array_equal(g1[k], g2[k], err_msg=k)
    assert np.abs(g2["stereo.W"]).max() > 0 and np.abs(g2["stereo.b"]).max() > 0


def test_the_model_feeds_the_cost_of_its_features_at_the_bin_centres():
    # the wiring: feature-map K (image K / STRIDE), the spec's bin centres, T as given
    spec, model, inputs, _ = _stereo_toy()
    vout, c = model.volume_forward(inputs, backend="numpy")
    enc, _ = model.encoder.forward(inputs.x)
    enc_prev, _ = model.encoder.forward(inputs.previous.x_prev)
    C = spec.feat_channels
    K = inputs.geometry.Ks.copy()
    K[:, :2] /= STRIDE
    (cost, _), _ = stereo_cost_forward(np.ascontiguousarray(enc[:, :C]),
                                       np.ascontiguousarray(enc_prev[:, :C]), K,
                                       inputs.previous.T_prev_from_cur, spec.bins.centres())
    np.testing.assert_array_equal(c.stereo.cost_values, cost)
    W, b = model.params["stereo.W"][:, :, 0, 0], model.params["stereo.b"]
    expected = enc[:, C:] + np.einsum("ok,vkij->voij", W, cost) + b[:, None, None]
    np.testing.assert_allclose(vout.depth_logits, expected, rtol=1e-13, atol=1e-13)


# ------------------------------------------------------------------------- (c) hand cases
def test_feature_map_intrinsics_put_pixel_centres_at_index_plus_half():
    # feature pixel (i, j) is the image point s (j + 0.5, i + 0.5); its ray point at depth d,
    # moved by T and projected with the image K, lands at s times the warp's (u', v')
    K_img = np.array([[[30.0, 0, 17.3], [0, 29.0, 11.8], [0, 0, 1]]])
    T = rigid([0.02, -0.05, 0.01], [0.4, -0.1, 0.3])[None]
    d = np.array([3.0, 7.5])
    Hf, Wf = 6, 8
    coords, in_front = stereo_warp_coords(feature_intrinsics(K_img), T, d, Hf, Wf)
    assert in_front.all()
    for k in range(2):
        for i in range(Hf):
            for j in range(Wf):
                uv1 = np.array([STRIDE * (j + 0.5), STRIDE * (i + 0.5), 1.0])
                X = d[k] * np.linalg.solve(K_img[0], uv1)
                Xp = T[0, :3, :3] @ X + T[0, :3, 3]
                proj = (K_img[0] @ (Xp / Xp[2]))[:2]
                np.testing.assert_allclose(STRIDE * coords[0, k, i, j], proj, atol=1e-9)


def _unit_texture(rng, V, C, H, W):
    f = rng.standard_normal((V, C, H, W))
    return f / np.linalg.norm(f, axis=1, keepdims=True)     # every pixel vector of norm 1


def test_static_camera_with_the_same_features_gives_no_depth_preference(rng):
    # T = I, f' = f (the first keyframe of a scene): every bin reads the pixel itself, the
    # cost is |f|^2 / C at every bin, and the branch adds the same W 1 c + b whatever the
    # scene's depth: no depth evidence
    V, C, Hf, Wf = 2, 4, 5, 6
    bins = DepthBins(1.0, 8.0, 8)
    f = rng.standard_normal((V, C, Hf, Wf))
    K = feature_intrinsics(np.tile([[20.0, 0, 12.0], [0, 20.0, 10.0], [0, 0, 1]], (V, 1, 1)))
    head = StereoDepthHead(bins.count, np.float64)
    head.params["W"][...] = rng.standard_normal(head.params["W"].shape)
    head.params["b"][...] = rng.standard_normal(bins.count)
    mono = np.zeros((V, bins.count, Hf, Wf))
    logits, cache = head.forward(f, f, K, np.tile(np.eye(4), (V, 1, 1)), bins.centres(), mono)
    cost = cache.cost_values
    for k in range(1, bins.count):
        np.testing.assert_array_equal(cost[:, k], cost[:, 0])
    np.testing.assert_allclose(cost[:, 0], (f * f).mean(axis=1), rtol=1e-14)
    W, b = head.params["W"][:, :, 0, 0], head.params["b"]
    np.testing.assert_allclose(logits, W.sum(1)[None, :, None, None] * cost[:, :1]
                               + b[None, :, None, None], rtol=1e-12, atol=1e-13)


def test_moved_camera_gives_the_true_depth_bin_the_highest_cost(rng):
    # A fronto-parallel textured plane at d* = 4 m (bin 3 of 1, 2, ..., 8 m). The current
    # camera sits b = 2 m to the right of the previous one (X' = X + (b, 0, 0)); with the
    # image fx = 16 px the feature map's is 4 px, so a point at depth d seen at column j
    # is at j + 4 b / d in the previous map: 2 feature pixels at d*. The current features
    # are the previous ones shifted by that: f[j] = f'[j + 2]. Every pixel vector has norm
    # 1, so by Cauchy-Schwarz the cost (1/C) f . w peaks, strictly, where w = f (d*): every
    # other bin samples other pixels or blends in a neighbour.
    V, C, Hf, Wf = 1, 8, 5, 12
    bins = DepthBins(1.0, 8.0, 8)
    K_img = np.array([[[16.0, 0, 2 * Wf], [0, 16.0, 2 * Hf], [0, 0, 1]]])
    f_prev = _unit_texture(rng, V, C, Hf, Wf)
    f_cur = _unit_texture(rng, V, C, Hf, Wf)                 # texture where f' has no pixel
    f_cur[..., :Wf - 2] = f_prev[..., 2:]
    T = rigid([0, 0, 0], [2.0, 0, 0])[None]
    head = StereoDepthHead(bins.count, np.float64)
    _, cache = head.forward(f_cur, f_prev, feature_intrinsics(K_img), T, bins.centres(),
                            np.zeros((V, bins.count, Hf, Wf)))
    cost = cache.cost_values[0]
    best = np.argmax(cost, axis=0)                           # (Hf, Wf)
    assert (best[:, :Wf - 2] == 3).all(), best
    np.testing.assert_allclose(cost[3, :, :Wf - 2], 1.0 / C, rtol=1e-12)
    others = np.delete(cost[:, :, :Wf - 2], 3, axis=0)
    assert (others < 1.0 / C - 1e-6).all()


# ---------------------------------------------------------------------- (d) two backends
def test_numba_and_numpy_backends_of_the_stereo_model_agree_in_float32():
    spec, m64, inputs64, targets64 = _stereo_toy()
    model = Img2Occ(np.random.default_rng(0), spec, np.float32)
    for k in model.params:
        model.params[k] = m64.params[k].astype(np.float32)
    prev = inputs64.previous
    inputs = inputs64._replace(x=inputs64.x.astype(np.float32),
                               previous=prev._replace(x_prev=prev.x_prev.astype(np.float32)))
    outs, grads = {}, {}
    for backend in ("numpy", "numba"):
        (vout, maps), cache = model.forward(inputs, backend=backend)
        assert vout.depth_logits.dtype == np.float32
        ds, dd = _cotangents(maps)
        outs[backend] = vout + maps[:3]
        grads[backend] = model.backward(ds.astype(np.float32), dd.astype(np.float32), cache)
    for a, b in zip(outs["numpy"], outs["numba"]):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5 * max(1.0, np.abs(a).max()))
    for k, a in grads["numpy"].items():
        np.testing.assert_allclose(a, grads["numba"][k], rtol=1e-3,
                                   atol=1e-4 * max(1.0, np.abs(a).max()), err_msg=k)


# ----------------------------------------------------------------------- (e) bad input
def test_bad_previous_frame_inputs_name_the_array():
    spec, model, inputs, _ = _stereo_toy()
    prev = inputs.previous
    with pytest.raises(ValueError, match="stereo model.*previous keyframe"):
        model.forward(inputs._replace(previous=None))
    with pytest.raises(ValueError, match="x_prev"):
        model.forward(inputs._replace(previous=prev._replace(x_prev=prev.x_prev[:1])))
    with pytest.raises(ValueError, match="x_prev"):
        model.forward(inputs._replace(previous=prev._replace(x_prev=prev.x_prev[:, :, :8])))
    with pytest.raises(ValueError, match="x_prev.*dtype"):
        model.forward(inputs._replace(previous=prev._replace(
            x_prev=prev.x_prev.astype(np.float32))))
    with pytest.raises(ValueError, match="T_prev_from_cur"):
        model.forward(inputs._replace(previous=prev._replace(
            T_prev_from_cur=prev.T_prev_from_cur[:, :3])))
    with pytest.raises(ValueError, match="T_prev_from_cur"):
        model.forward(inputs._replace(previous=prev._replace(
            T_prev_from_cur=prev.T_prev_from_cur[:1])))
    sheared = prev.T_prev_from_cur.copy()
    sheared[0, 0, 1] += 0.1
    with pytest.raises(ValueError, match="T_prev_from_cur.*rigid"):
        model.forward(inputs._replace(previous=prev._replace(T_prev_from_cur=sheared)))
    feats, _ = model.previous_features(inputs)
    with pytest.raises(ValueError, match="features"):
        model.forward(inputs._replace(previous=prev._replace(features=feats[:, :, 1:])))
    # a monocular model ignores a previous frame: the same outputs
    spec0, mono, inputs0, _ = toy_model(GRADCHECK_SEED)
    (a, _), _ = mono.forward(inputs0)
    (b, _), _ = mono.forward(inputs0._replace(previous=prev))
    np.testing.assert_array_equal(a.density_logit, b.density_logit)


# ------------------------------------------------------------- the previous keyframe's data
def _forward_camera():
    """camera -> ego of a camera looking along ego x (OpenCV: x right, y down, z forward)."""
    C = np.eye(4)
    C[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)
    C[:3, 3] = [1.5, 0.2, 1.6]
    return C


def _moved(x):
    E = np.eye(4)
    E[0, 3] = x
    return E


def test_camera_motion_direction():
    # the ego drove 1 m forward from the previous keyframe: a point at depth d on the current
    # optical axis is 1 m further from the previous camera, X' = X + (0, 0, 1)
    C = _forward_camera()[None]
    T = camera_motion(C, C, _moved(11.0), _moved(10.0))
    np.testing.assert_allclose(T[0], rigid([0, 0, 0], [0, 0, 1.0]), atol=1e-12)
    # the toy's turned ring, static ego: T = C_prev^-1 C_cur
    spec = _stereo(toy_spec())
    _, c_cur = toy_rig(spec)
    _, c_prev = toy_rig(spec, yaw0_deg=174.0)
    T = camera_motion(c_cur, c_prev, np.eye(4), np.eye(4))
    for v in range(spec.num_cameras):
        np.testing.assert_allclose(T[v], np.linalg.inv(c_prev[v]) @ c_cur[v], atol=1e-12)
    with pytest.raises(ValueError, match="ego_to_global \\(previous keyframe\\)"):
        camera_motion(c_cur, c_prev, np.eye(4), 2 * np.eye(4))


class _Scene:
    """A data set of two scenes of toy keyframes (3 + 1), the ego driving forward 1 m per
    keyframe (``TinyDataset``'s readers that ``previous_frame.py`` uses)."""

    def __init__(self, spec, seed=0):
        from rwref.img2occ.toy import make_toy_scene
        self.spec = spec
        self.scene = make_toy_scene(np.random.default_rng(seed), spec)
        self.index = [("a", 0, None), ("a", 1, None), ("a", 2, None), ("b", 0, None)]
        self.scene_ranges = {"a": (0, 3), "b": (3, 4)}
        self.K = {i: self.scene.K.copy() for i in range(4)}
        self.reads = []

    def __len__(self):
        return len(self.index)

    def cameras(self, i):
        self.reads.append(i)
        return self.scene.images + np.uint8(i), self.K[i], self.scene.cam_to_ego

    def calibration(self, i):
        return self.K[i], self.scene.cam_to_ego

    def ego_to_global(self, i):
        return _moved(float(i))


def test_previous_keyframe_of_a_data_set_sample():
    spec = _stereo(toy_spec())
    ds = _Scene(spec)
    assert [previous_index(ds, i) for i in range(4)] == [0, 0, 1, 3]
    with pytest.raises(ValueError, match="out of range"):
        previous_index(ds, 4)
    # the first keyframe of a scene (0 and 3) pairs with itself, not moved
    for i in (0, 3):
        inputs = sample_inputs(ds, i, spec, np.float64)
        assert inputs.previous.x_prev is inputs.x
        np.testing.assert_array_equal(inputs.previous.T_prev_from_cur,
                                      np.tile(np.eye(4), (2, 1, 1)))
    # keyframe 2: the images of keyframe 1 and the 1 m of ego motion between them
    ds.reads.clear()
    inputs = sample_inputs(ds, 2, spec, np.float64)
    assert ds.reads == [2, 1]
    ref, _ = toy_inputs(ds.scene._replace(images=ds.scene.images + np.uint8(1)), spec)
    np.testing.assert_array_equal(inputs.previous.x_prev, ref.x)
    np.testing.assert_allclose(
        inputs.previous.T_prev_from_cur,
        camera_motion(ds.scene.cam_to_ego, ds.scene.cam_to_ego, _moved(2.0), _moved(1.0)))
    # a monocular spec: the inputs as they were, nothing read
    mono = toy_spec()
    ds.reads.clear()
    plain = toy_inputs(ds.scene, mono)[0]
    assert with_previous_frame(plain, ds, 2, mono) is plain and ds.reads == []
    # the cost warps with one K per camera
    ds.K[1] = ds.K[1] * np.array([1.01, 1, 1])[:, None]
    with pytest.raises(ValueError, match="K \\(previous keyframe \\(sample 1\\) of sample 2\\)"):
        sample_inputs(ds, 2, spec)
    # the previous keyframe's images are checked like the current ones
    ds.K[1] = ds.scene.K
    ds.cameras = lambda i: (ds.scene.images[:, :8], ds.scene.K, ds.scene.cam_to_ego) \
        if i == 1 else _Scene.cameras(ds, i)
    with pytest.raises(ValueError, match="images.*previous keyframe"):
        sample_inputs(ds, 2, spec)


# ------------------------------------------------------------------ (f) old checkpoints
def test_a_meta_without_stereo_loads_as_monocular(tmp_path):
    spec = toy_spec()
    meta = spec.to_meta()
    assert meta["stereo"] is False
    assert ModelSpec.from_meta(meta) == spec
    assert ModelSpec.from_meta(_stereo(spec).to_meta()).stereo is True
    del meta["stereo"]                                    # written before the field existed
    assert ModelSpec.from_meta(meta) == spec and ModelSpec.from_meta(meta).stereo is False
    with pytest.raises(ValueError, match="stereo"):
        ModelSpec.from_meta({**meta, "stereo": 1})
    model = Img2Occ(np.random.default_rng(0), spec)
    path = tmp_path / "checkpoint.npz"
    save_checkpoint(path, model.params, meta={"model": "img2occ", "preset": "smoke",
                                              "spec": meta})
    loaded, _ = load_img2occ(path)
    assert loaded.spec.stereo is False and set(loaded.params) == set(model.params)
    stereo = Img2Occ(np.random.default_rng(0), _stereo(spec))
    save_checkpoint(path, stereo.params, meta={"model": "img2occ", "preset": "smoke",
                                               "spec": stereo.spec.to_meta()})
    loaded, _ = load_img2occ(path)
    assert loaded.spec.stereo is True and "stereo.W" in loaded.params


# ------------------------------------------------------------------------ (g) the CLI flag
def test_the_stereo_flag_reaches_the_spec_and_a_resume_keeps_the_checkpoints():
    from rwref.cli import build_parser
    from rwref.img2occ.cli import train_options
    from rwref.img2occ.train import TrainOptions, options_from_meta, run_spec

    def opts(*extra):
        return train_options(build_parser().parse_args(
            ["train", "img2occ", "--data", "d", "--out", "o", *extra]))

    assert opts().stereo is False and opts() == TrainOptions()
    on = opts("--stereo")
    assert on.stereo is True
    spec, o = run_spec("smoke", on)
    assert spec.stereo is True and o.stereo is True
    assert spec == dataclasses.replace(ModelSpec.from_preset("smoke"), stereo=True)
    assert run_spec("smoke", opts())[0] == ModelSpec.from_preset("smoke")
    # resuming: the checkpoint's spec decides; --stereo on a monocular run is refused
    stereo_meta = {"spec": spec.to_meta()}
    spec2, o2 = run_spec("smoke", opts(), stereo_meta)
    assert spec2.stereo is True and o2.stereo is True
    mono_meta = {"spec": ModelSpec.from_preset("smoke").to_meta()}
    with pytest.raises(ValueError, match="monocular run"):
        run_spec("smoke", on, mono_meta)
    old = dict(mono_meta["spec"])
    del old["stereo"]
    assert run_spec("smoke", opts(), {"spec": old})[0].stereo is False
    assert options_from_meta({"options": {"steps": 3}}).stereo is False   # an old run's options


@pytest.mark.slow
def test_stereo_training_run_and_labels(smoke_data, tmp_path, capsys):
    """`rwref train img2occ --stereo` on the smoke preset: the training step, validation and
    calibration run with the previous keyframe; the checkpoint is a stereo model, a resume
    without the flag continues it, and `rwref labels generate` reads its previous frames."""
    from rwref.cli import main
    from rwref.config import get_preset
    from rwref.core.checkpoint import load_checkpoint
    from rwref.data.dataset import TinyDataset
    from rwref.img2occ.train import TrainOptions, train_img2occ
    run = tmp_path / "run"
    opts = TrainOptions(steps=3, val_every=2, val_samples=1, encoder_steps=0, warmup=1,
                        checkpoint_every=1, stereo=True)
    part = train_img2occ(smoke_data, "smoke", run, opts, progress=False, stop_after=2)
    assert part["steps"] == 2 and "2" in part["val"]         # validated with previous frames
    params, _, meta = load_checkpoint(run / "checkpoint.npz")
    assert meta["spec"]["stereo"] is True and meta["options"]["stereo"] is True
    assert {"stereo.W", "stereo.b"} <= set(params)
    assert np.abs(params["stereo.W"]).max() > 0              # the branch learnt something
    # resumed by the CLI without --stereo: the checkpoint's spec; then calibrated
    assert main(["train", "img2occ", "--data", smoke_data, "--preset", "smoke", "--out",
                 str(run), "--steps", "3", "--val-every", "2", "--val-samples", "1",
                 "--encoder-steps", "0", "--checkpoint-every", "1", "--no-progress"]) == 0
    _, _, meta = load_checkpoint(run / "checkpoint.npz")
    assert meta["step"] == 3 and meta["spec"]["stereo"] is True
    assert (run / "calibration.json").is_file()
    mono = tmp_path / "mono"
    assert main(["train", "img2occ", "--data", smoke_data, "--preset", "smoke", "--out",
                 str(mono), "--steps", "1", "--val-samples", "0", "--encoder-steps", "0",
                 "--no-progress"]) == 0
    assert main(["train", "img2occ", "--data", smoke_data, "--preset", "smoke", "--out",
                 str(mono), "--steps", "2", "--stereo", "--no-progress"]) == 2
    assert "monocular run" in capsys.readouterr().err
    assert main(["labels", "generate", "--checkpoint", str(run / "checkpoint.npz"), "--data",
                 smoke_data, "--out", str(tmp_path / "labels"), "--no-progress"]) == 0
    # a stereo model run on data set inputs without the previous frame says what is missing
    model, _ = load_img2occ(run / "checkpoint.npz")
    ds = TinyDataset(smoke_data, get_preset("smoke"), "train")
    inputs = sample_inputs(ds, 1, model.spec)
    assert inputs.previous is not None and not np.array_equal(inputs.previous.x_prev, inputs.x)
    with pytest.raises(ValueError, match="previous keyframe"):
        model.volume_forward(inputs._replace(previous=None))
