"""Multi-frame 2D labels (img2occ/multiframe.py): Eq. 6-7 on the neighbour keyframes' cameras.

The gradcheck runs on a smoke-sized scene (5 Gaussians, two 20 x 16 neighbour cameras);
the other tests pin the pose direction, the identity-motion case, the moving-object
mask, the scene boundaries, bad input and the training options.
"""

import importlib.util
import os

import numpy as np
import pytest

from _margins import camera_margins
from rwref.data.classes import DYNAMIC_CLASSES
from rwref.data.transforms import make_transform, quat_from_yaw, quat_to_rotmat
from rwref.img2occ.inputs import IGNORE, prepare_targets
from rwref.img2occ.losses import img2occ_loss_backward
from rwref.img2occ.multiframe import (CameraGaussians, NeighbourTargets, Neighbours,
                                      box_pixel_mask, load_neighbours, multiframe_loss_backward,
                                      multiframe_loss_forward, neighbour_indices,
                                      neighbour_targets, neighbour_views, stack_neighbours,
                                      stack_views)
from rwref.img2occ.objective import Img2OccObjective
from rwref.img2occ.toy import toy_spec
from rwref.nn.gradcheck import assert_gradcheck

# this folder's conftest by path (see test_model.py)
_spec = importlib.util.spec_from_file_location(
    "_img2occ_conftest", os.path.join(os.path.dirname(__file__), "conftest.py"))
_conftest = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_conftest)

SMOKE = os.path.join(os.path.dirname(__file__), "..", "..", "tiny_data", "smoke")
H, W = 16, 20
FX = 16.0                                   # fx = fy; principal point at the image centre
BACKGROUND = np.array([0.0, 0.0, 0.0, 1.0])  # 4 channels, the last one "free"


def forward_camera(height=1.0):
    """One camera at the ego origin, ``height`` up, looking along ego +x: K (1, 3, 3) and
    cam_to_ego (1, 4, 4) (OpenCV x right = ego -y, y down = ego -z, z = ego x)."""
    K = np.array([[[FX, 0, W / 2], [0, FX, H / 2], [0, 0, 1.0]]])
    R = np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])
    return K, make_transform(R, [0, 0, height])[None]


def pose(x, y, yaw):
    return make_transform(quat_to_rotmat(quat_from_yaw(yaw)), [x, y, 0.0])


def one_camera_spec():
    return toy_spec(shape=(8, 8, 3), voxel_size=1.0, image_hw=(H, W), num_cameras=1)


def two_neighbours():
    """Frame t at a turned global pose; frames t-1 (1 m back, a little turned) and t+1."""
    spec = one_camera_spec()
    K, c2e = forward_camera()
    e2g_t = pose(10.0, 5.0, 0.3)
    moves = {-1: make_transform(quat_to_rotmat(quat_from_yaw(0.05)), [-1.0, 0.3, 0.0]),
             +1: make_transform(np.eye(3), [1.2, -0.2, 0.0])}
    return [neighbour_views(spec, K, c2e, e2g_t, e2g_t @ moves[j], j) for j in (-1, 1)]


def render_cameras(g, views):
    return [CameraGaussians(g["means"], g["quats"], g["scales"], g["opacities"][u],
                            g["colors"][u]) for u in range(views.viewmats.shape[0])]


def gradcheck_scene():
    """5 Gaussians 6-9 m ahead, per-camera opacities and colours (positive, summing to 0.9),
    labels and depths at the pixels they cover; a margin from every discontinuity."""
    views = stack_views(two_neighbours())
    empty = NeighbourTargets(np.zeros((2, H, W), np.int64), np.zeros((2, H, W)),
                             np.zeros((2, H, W), bool), np.zeros((2, H, W), bool))
    for seed in range(50):
        rng = np.random.default_rng(seed)
        n = 5
        x = rng.uniform(6, 9, n)
        means = np.stack([x, rng.uniform(-0.25, 0.25, n) * x,
                          1 + rng.uniform(-0.15, 0.15, n) * x], 1)
        col = rng.uniform(0.1, 1, (2, n, 4))
        col[..., 3] = 0
        col *= 0.9 / col.sum(-1, keepdims=True)
        g = dict(means=means, quats=rng.standard_normal((n, 4)),
                 scales=rng.uniform(0.25, 0.6, (n, 3)), opacities=rng.uniform(0.3, 0.9, (2, n)),
                 colors=col)
        out, _ = multiframe_loss_forward(render_cameras(g, views), views, empty, BACKGROUND,
                                         backend="numpy")
        mask = out.alpha > 0.25
        labels = np.where(mask, rng.integers(0, 3, mask.shape), IGNORE)
        depth = np.where(mask, out.depth / np.maximum(out.alpha, 1e-9)
                         * rng.uniform(0.9, 1.1, mask.shape), 0.0)
        targets = NeighbourTargets(labels, depth, mask, np.zeros_like(mask))
        worst = min(min(m[k] for k in ("skip", "clamp", "stop", "radius"))
                    for m in (camera_margins(means, g["quats"], g["scales"], g["opacities"][u],
                                             views.viewmats[u], views.Ks[u], W, H, mask[u])
                              for u in range(2)))
        z = np.stack([means @ views.viewmats[u, :3, :3].T[:, 2] + views.viewmats[u, 2, 3]
                      for u in range(2)])
        gap = np.diff(np.sort(z, axis=1), axis=1).min()
        if worst > 1e-3 and gap > 1e-2 and mask.sum(axis=(1, 2)).min() >= 10:
            return g, views, targets
    raise RuntimeError("gradcheck_scene: no scene with margins found")


@pytest.mark.parametrize("metric_depth_weight", [0.0, 0.6])
def test_gradcheck_of_the_multiframe_loss_on_the_gaussians(metric_depth_weight):
    """Eq. 6-7 on two neighbour cameras (and with L_md on them too), back through render()
    to the means, rotations, scales and the per-camera opacities and colours; float64,
    every entry."""
    g, views, targets = gradcheck_scene()
    weights = np.array([0.5, 1.5, 1.0, 2.0])
    if metric_depth_weight:   # L_md's kink |D - d| = 0 is far from every supervising pixel
        out, _ = multiframe_loss_forward(render_cameras(g, views), views, targets, BACKGROUND,
                                         backend="numpy")
        rel = np.abs(out.depth - targets.depth)[targets.mask] / targets.depth[targets.mask]
        assert rel.min() > 1e-3

    def forward(means, quats, scales, opacities, colors):
        cams = render_cameras(dict(means=means, quats=quats, scales=scales, opacities=opacities,
                                   colors=colors), views)
        out, cache = multiframe_loss_forward(cams, views, targets, BACKGROUND, weights, 0.7,
                                             backend="numpy",
                                             metric_depth_weight=metric_depth_weight)
        return np.float64(out.values.total), cache

    def backward(dloss, cache):
        gr = multiframe_loss_backward(dloss, cache)
        return {"dmeans": sum(x.dmeans for x in gr), "dquats": sum(x.dquats for x in gr),
                "dscales": sum(x.dscales for x in gr),
                "dopacities": np.stack([x.dopacities for x in gr]),
                "dcolors": np.stack([x.dcolors for x in gr])}

    out, _ = forward(**g)
    assert out > 0
    rep = assert_gradcheck(forward, backward, g, rng=np.random.default_rng(0))
    assert {r.name for r in rep.inputs} == set(g)
    assert all(r.max_abs > 0 or abs(r.analytic) > 0 for r in rep.inputs)


def test_the_neighbour_metric_depth_term_adds_the_mean_relative_depth_error():
    """values.total with L_md = Eq. 6-7's total + w (1/n) sum |D' - d'| / d', by hand over
    the supervising pixels of both neighbour cameras; values.md is that mean; a negative
    weight is refused by name."""
    g, views, targets = gradcheck_scene()
    cams = render_cameras(g, views)
    plain, _ = multiframe_loss_forward(cams, views, targets, BACKGROUND, backend="numpy")
    with_md, _ = multiframe_loss_forward(cams, views, targets, BACKGROUND, backend="numpy",
                                         metric_depth_weight=0.6)
    m = targets.mask
    by_hand = np.mean(np.abs(plain.depth[m] - targets.depth[m]) / targets.depth[m])
    assert plain.values.md == 0.0
    assert with_md.values.md == pytest.approx(by_hand, rel=1e-12)
    assert with_md.values.total == pytest.approx(plain.values.total + 0.6 * by_hand, rel=1e-12)
    assert (with_md.values.sem, with_md.values.dep) == (plain.values.sem, plain.values.dep)
    with pytest.raises(ValueError, match="metric_depth_weight"):
        multiframe_loss_forward(cams, views, targets, BACKGROUND, backend="numpy",
                                metric_depth_weight=-1.0)


def test_the_pose_direction_puts_the_blob_where_the_neighbour_camera_sees_it():
    """A Gaussian 10 m ahead of frame t; frame s is 4 m further and 2 m to the left, so
    its camera sees the Gaussian 6 m ahead and 2.0625 m to the right: at pixel (8, 15),
    at depth 6. The inverse motion would put it 14 m ahead on the left (column 7)."""
    spec = one_camera_spec()
    K, c2e = forward_camera()
    e2g_t = pose(100.0, 50.0, 0.6)
    e2g_s = e2g_t @ make_transform(np.eye(3), [4.0, 2.0, 0.0])
    views = neighbour_views(spec, K, c2e, e2g_t, e2g_s, 1)
    np.testing.assert_allclose(views.cam_centres, [[4.0, 2.0, 1.0]], atol=1e-9)
    p = np.array([[10.0, -0.0625, 0.8125]])
    g = CameraGaussians(p, np.array([[1.0, 0, 0, 0]]), np.full((1, 3), 0.1), np.array([0.9]),
                        np.array([[0.0, 0.0, 1.0, 0.0]]))
    labels = np.full((1, H, W), IGNORE)
    labels[0, 8, 15] = 2
    depth = np.zeros((1, H, W))
    depth[0, 8, 15] = 6.0
    targets = NeighbourTargets(labels, depth, labels != IGNORE, np.zeros((1, H, W), bool))
    out, _ = multiframe_loss_forward([g], views, targets, BACKGROUND, backend="numpy")
    assert out.alpha[0, 8, 15] > 0.5
    assert out.depth[0, 8, 15] / out.alpha[0, 8, 15] == pytest.approx(6.0, abs=1e-9)
    assert np.argmax(out.semantic[0, 8, 15]) == 2
    assert out.alpha[0, :, :10].max() < 1e-3            # nothing on the left half
    assert out.values.sem < 0.2                          # -log S[2] at the labelled pixel


def test_identity_motion_makes_the_neighbour_term_the_current_frame_term():
    """Neighbours t-1 and t+1 that are frame t itself (same poses, cameras and labels; no
    dynamic pixels): L_nb equals frame t's Eq. 7, so L = (1 + w) L_t and every parameter
    gradient is (1 + w) times that of the current frame alone."""
    spec, model, inputs, _ = _conftest.toy_model()
    from rwref.img2occ.toy import make_toy_scene
    scene = make_toy_scene(np.random.default_rng(_conftest.GRADCHECK_SEED), spec)
    dyn = np.isin(scene.sem2d, DYNAMIC_CLASSES)
    assert dyn.any()                                     # the toy scene has cars and people
    sem2d = np.where(dyn, IGNORE, scene.sem2d).astype(np.uint8)
    depth2d = np.where(dyn, 0, scene.depth2d).astype(np.float32)
    targets = prepare_targets(spec, sem2d, depth2d, scene.K, scene.cam_to_ego, np.float64)
    e2g = np.eye(4)
    views = neighbour_views(spec, scene.K, scene.cam_to_ego, e2g, e2g, 1)
    np.testing.assert_array_equal(views.viewmats, inputs.geometry.viewmats)
    np.testing.assert_array_equal(views.frustum, inputs.geometry.frustum)
    turned = pose(3.0, -2.0, 1.1)                        # the same motion-free case, turned
    np.testing.assert_allclose(neighbour_views(spec, scene.K, scene.cam_to_ego, turned,
                                               turned).viewmats, views.viewmats, atol=1e-12)
    nt = neighbour_targets(spec, sem2d, depth2d, views, np.zeros((0, 7)), np.float64)
    np.testing.assert_array_equal(nt.mask, targets.mask)
    neighbours = stack_neighbours([Neighbours(views._replace(offsets=views.offsets * j), nt)
                                   for j in (-1, 1)])
    kw = dict(class_weights=np.linspace(0.5, 2.0, 18), depth_weight=0.8, backend="numpy")
    alone = Img2OccObjective(model, **kw)
    both = Img2OccObjective(model, neighbour_weight=0.5, **kw)
    v0, _, _, c0 = alone.run(inputs, targets)
    v1, _, _, c1 = both.run(inputs, targets, neighbours)
    assert v1.nb == pytest.approx(v0.total, rel=1e-13)
    assert v1.total == pytest.approx(1.5 * v0.total, rel=1e-13)
    g0, g1 = alone.backward(1.0, c0)[1], both.backward(1.0, c1)[1]
    assert set(g0) == set(g1) == set(model.params)
    for k in g0:
        np.testing.assert_allclose(g1[k], 1.5 * g0[k], rtol=1e-9, atol=1e-13, err_msg=k)
    # L_md on the neighbours (weight 0.3) is the current frame's L_md (weight 0.3) there
    md_t = Img2OccObjective(model, metric_depth_weight=0.3, **kw)
    md_nb = Img2OccObjective(model, neighbour_weight=0.5, neighbour_metric_depth_weight=0.3, **kw)
    v2, _, _, c2 = md_t.run(inputs, targets)
    v3, _, _, c3 = md_nb.run(inputs, targets, neighbours)
    assert v2.md > 0 and v3.md == 0.0                    # L_md of frame t is off in md_nb
    assert v3.nb == pytest.approx(v2.total, rel=1e-13)
    assert v3.total == pytest.approx(v0.total + 0.5 * v2.total, rel=1e-13)
    g2, g3 = md_t.backward(1.0, c2)[1], md_nb.backward(1.0, c3)[1]
    for k in g0:
        np.testing.assert_allclose(g3[k], g0[k] + 0.5 * g2[k], rtol=1e-9, atol=1e-13, err_msg=k)


def test_projected_boxes_mask_the_pixels_a_hand_projection_gives():
    """A 4 x 2 x 2 m box 8-12 m ahead of a camera 1 m up: its corners project to
    u in [8, 12], v in [6, 10], so pixels rows 6-9, columns 8-11 (centres inside)."""
    K, c2e = forward_camera()
    from rwref.img2occ.geometry import viewmats_from_cam_to_ego
    vm = viewmats_from_cam_to_ego(c2e)[0]
    box = np.array([[10.0, 0.0, 1.0, 2.0, 4.0, 2.0, 0.0]])      # x, y, z, w, l, h, yaw
    m = box_pixel_mask(box, vm, K[0], (H, W))
    want = np.zeros((H, W), bool)
    want[6:10, 8:12] = True
    np.testing.assert_array_equal(m, want)
    # the same box turned by 90 degrees: length across, so u in [10 -/+ 16 * 2 / 9]
    m90 = box_pixel_mask(box + [0, 0, 0, 0, 0, 0, np.pi / 2], vm, K[0], (H, W))
    assert m90[8].nonzero()[0].tolist() == list(range(6, 14))
    assert not box_pixel_mask(box * [-1, 1, 1, 1, 1, 1, 1], vm, K[0], (H, W)).any()  # behind
    around = box_pixel_mask(np.array([[0.5, 0.0, 1.0, 2.0, 4.0, 2.0, 0.0]]), vm, K[0], (H, W))
    assert around.all()                      # a box around the camera covers the whole image


def test_dynamic_pixels_are_removed_and_get_no_gradient():
    """Neighbour pixels with a dynamic class or inside a projected dynamic box leave the
    loss: their cotangents are 0, and their labels can be anything."""
    spec = toy_spec()
    from rwref.img2occ.toy import make_toy_scene
    scene = make_toy_scene(np.random.default_rng(0), spec)
    views = neighbour_views(spec, scene.K, scene.cam_to_ego, np.eye(4), np.eye(4), 1)
    box = np.array([[-2.5, 0.5, 0.5, 1.0, 1.0, 1.0, 0.0]])      # on the ground, static labels
    nt = neighbour_targets(spec, scene.sem2d, scene.depth2d, views, box, np.float64)
    full = prepare_targets(spec, scene.sem2d, scene.depth2d, scene.K, scene.cam_to_ego, np.float64)
    by_class = np.isin(scene.sem2d, DYNAMIC_CLASSES) & full.mask
    by_box = full.mask & nt.dynamic & ~np.isin(scene.sem2d, DYNAMIC_CLASSES)
    assert by_class.sum() > 0 and by_box.sum() > 0
    np.testing.assert_array_equal(nt.mask, full.mask & ~nt.dynamic)
    assert (nt.labels[nt.dynamic] == IGNORE).all() and (nt.depth[nt.dynamic] == 0).all()

    spec_, model, inputs, _ = _conftest.toy_model(0, spec)
    obj = Img2OccObjective(model, backend="numpy")

    def nb_grads(sem2d, depth2d):
        t = neighbour_targets(spec, sem2d, depth2d, views, box, np.float64)
        values, _, _, cache = obj.run(inputs, full, Neighbours(views, t))
        dsem, ddep = img2occ_loss_backward(1.0, cache.term("nb").loss.loss)   # the maps' cotangents
        return values.nb, dsem, ddep, obj.backward(1.0, cache)[1]

    l0, dsem, ddep, g0 = nb_grads(scene.sem2d, scene.depth2d)
    assert not dsem[nt.dynamic].any() and not ddep[nt.dynamic].any()
    assert np.abs(ddep[nt.mask]).max() > 0 and np.abs(dsem[nt.mask]).max() > 0
    # other labels and depths at the removed pixels: the same loss and gradients
    sem2 = np.where(nt.dynamic & full.mask, 7, scene.sem2d).astype(np.uint8)
    dep2 = np.where(nt.dynamic & full.mask, scene.depth2d * 0.8, scene.depth2d).astype(np.float32)
    l1, _, _, g1 = nb_grads(sem2, dep2)
    assert l1 == l0
    for k in g0:
        np.testing.assert_array_equal(g0[k], g1[k], err_msg=k)
    # a change at supervising pixels does change the loss (the check can fail)
    assert nb_grads(np.where(nt.mask, 16, scene.sem2d).astype(np.uint8), dep2)[0] != l0


def test_neighbours_outside_the_scene_are_skipped():
    assert neighbour_indices(0, (0, 14), 2) == [1, 2]                 # scene start
    assert neighbour_indices(13, (0, 14), 2) == [11, 12]              # scene end
    assert neighbour_indices(14, (14, 28), 1) == [15]                 # next scene's start
    assert neighbour_indices(5, (3, 7), 4) == [3, 4, 6]               # short scene
    assert neighbour_indices(5, (3, 7), 0) == []
    if not os.path.isdir(SMOKE):
        pytest.skip("tiny_data/smoke not present")
    from rwref.config import get_preset
    from rwref.data.dataset import TinyDataset
    from rwref.img2occ.model import ModelSpec
    preset = get_preset("smoke")
    ds = TinyDataset(SMOKE, preset, "all")
    spec = ModelSpec.from_preset(preset)
    (a, b), (c, d) = sorted(ds.scene_ranges.values())
    assert b == c                            # scene 2 starts right after scene 1's last frame
    last = load_neighbours(ds, b - 1, spec, 1)        # only t-1: t+1 would be scene 2
    assert last.views.offsets.tolist() == [-1] * 6
    first = load_neighbours(ds, c, spec, 2)           # only t+1, t+2 of scene 2
    assert first.views.offsets.tolist() == [1] * 6 + [2] * 6
    # the poses, composed independently: camera -> ego_t = E_t^-1 E_s C_s
    K, c2e = ds.calibration(b - 2)
    want = np.linalg.inv(ds.ego_to_global(b - 1)) @ ds.ego_to_global(b - 2) @ c2e
    np.testing.assert_allclose(last.views.cam_to_ego, want, atol=1e-9)
    np.testing.assert_allclose(last.views.viewmats, np.linalg.inv(want), atol=1e-9)
    _, K_img, c2e_img = ds.cameras(b - 2)                      # the reader that decodes images
    np.testing.assert_array_equal(K, K_img)
    np.testing.assert_array_equal(c2e, c2e_img)
    t = last.targets
    assert t.dynamic.any() and t.mask.any() and not (t.mask & t.dynamic).any()
    assert load_neighbours(ds, a, spec, 0) is None


def test_bad_neighbour_input_names_the_problem():
    spec = one_camera_spec()
    K, c2e = forward_camera()
    e2g = pose(1.0, 2.0, 0.1)
    bad = e2g.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match=r"ego_to_global \(neighbour frame t-1\).*non-finite"):
        neighbour_views(spec, K, c2e, e2g, bad, -1)
    with pytest.raises(ValueError, match=r"ego_to_global \(frame t\)"):
        neighbour_views(spec, K, c2e, bad, e2g, 1)
    views = neighbour_views(spec, K, c2e, e2g, e2g, 2)
    sem = np.full((1, H, W), IGNORE, np.uint8)
    with pytest.raises(ValueError, match=r"sem2d \(neighbour frame t\+2\)"):
        neighbour_targets(spec, sem[:, :, :-1], np.zeros((1, H, W), np.float32), views, [])
    with pytest.raises(ValueError, match=r"depth2d \(neighbour frame t\+2\)"):
        neighbour_targets(spec, sem, np.zeros((2, H, W), np.float32), views, [])
    t = neighbour_targets(spec, sem, np.zeros((1, H, W), np.float32), views, [])
    g = CameraGaussians(np.array([[5.0, 0, 1]]), np.array([[1.0, 0, 0, 0]]),
                        np.full((1, 3), 0.2), np.array([0.5]), np.array([[0.5, 0, 0, 0]]))
    with pytest.raises(ValueError, match="targets.labels"):
        multiframe_loss_forward([g], views, t._replace(labels=t.labels[:, :-1]), BACKGROUND,
                                backend="numpy")
    with pytest.raises(ValueError, match="2 camera sets for 1 neighbour cameras"):
        multiframe_loss_forward([g, g], views, t, BACKGROUND, backend="numpy")
    with pytest.raises(ValueError, match="k >= 0"):
        neighbour_indices(3, (0, 5), -1)


def test_training_options_flags_and_old_meta(tmp_path):
    from rwref.cli import build_parser
    from rwref.img2occ.cli import train_options
    from rwref.img2occ.train import TrainOptions, options_from_meta, train_img2occ
    args = build_parser().parse_args(["train", "img2occ", "--data", "d", "--out", "o",
                                      "--multi-frame", "2", "--neighbour-weight", "0.5",
                                      "--paper-loss"])
    opts = train_options(args)
    assert (opts.multi_frame, opts.neighbour_weight, opts.sem2d_weight) == (2, 0.5, 0.0)
    assert opts.neighbour_metric_depth_weight == 0.0
    md = train_options(build_parser().parse_args(["train", "img2occ", "--data", "d", "--out",
                                                  "o", "--neighbour-metric-depth-weight", "0.3"]))
    assert md.neighbour_metric_depth_weight == 0.3
    default = train_options(build_parser().parse_args(["train", "img2occ", "--data", "d",
                                                       "--out", "o"]))
    assert (default.multi_frame, default.neighbour_weight) == (None, 1.0)   # the preset's K
    from rwref.config import get_preset
    assert get_preset("tiny").img2occ.multi_frame == 2 == get_preset("paper").img2occ.multi_frame
    assert get_preset("smoke").img2occ.multi_frame == 0
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "img2occ", "--data", "d", "--out", "o",
                                   "--multi-frame", "-1"])
    # a meta written before the fields existed: the run trained on frame t alone
    old = {"options": {"seed": 3, "depth_weight": 0.5, "a_field_from_the_future": 1}}
    o = options_from_meta(old)
    assert (o.multi_frame, o.neighbour_weight, o.seed, o.depth_weight) == (0, 1.0, 3, 0.5)
    assert o.neighbour_metric_depth_weight == 0.0
    assert options_from_meta({"options": {"multi_frame": 2}}).multi_frame == 2
    with pytest.raises(ValueError, match="multi_frame"):
        train_img2occ(tmp_path, "smoke", tmp_path / "run", TrainOptions(multi_frame=-1),
                      progress=False)
    with pytest.raises(ValueError, match="neighbour_metric_depth_weight"):
        train_img2occ(tmp_path, "smoke", tmp_path / "run",
                      TrainOptions(neighbour_metric_depth_weight=-0.5), progress=False)
    if not os.path.isdir(SMOKE):
        return
    # resuming a run of the old kind (no multi_frame in its meta) with K = 1 is refused
    from rwref.core.checkpoint import save_checkpoint
    from rwref.img2occ.run_files import CHECKPOINT_NAME
    run = tmp_path / "old_run"
    run.mkdir()
    save_checkpoint(run / CHECKPOINT_NAME, {}, {}, {"model": "img2occ", "preset": "smoke",
                                                    "options": {"seed": 0}})
    with pytest.raises(ValueError, match="multi_frame=0, this run has multi_frame=1"):
        train_img2occ(SMOKE, "smoke", run, TrainOptions(multi_frame=1), progress=False)
