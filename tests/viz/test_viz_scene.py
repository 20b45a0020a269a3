import numpy as np
import pytest

from rwref.config import get_preset
from rwref.data.classes import FREE
from rwref.viz.scene import (EGO_FORWARD_SHIFT, EGO_LENGTH, EGO_WIDTH, OccupancyScene,
                             ego_box_object, frustum_segments)

SMOKE = get_preset("smoke").grid


def _occ(rng):
    occ = np.full(SMOKE.shape, FREE, dtype=np.uint8)
    occ[:, :, 0] = 11
    occ[rng.random(SMOKE.shape) < 0.05] = 4
    return occ


def _by_path(cmds, kind):
    return {c["path"]: c for c in cmds if c["type"] == kind}


def test_frustum_corners_project_back_to_the_image_corners():
    K = np.array([[120.0, 0, 80], [0, 110.0, 45], [0, 0, 1]])
    # camera looking forward (+x ego): camera z = ego x, camera x = -ego y, camera y = -ego z
    T = np.eye(4)
    T[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]])
    T[:3, 3] = (1.7, 0.1, 1.5)
    pts = frustum_segments(K, T, (90, 160), depth=3.0)
    assert pts.shape == (16, 3)
    assert np.allclose(pts[0::2][:4], T[:3, 3])                  # the apex is the camera centre
    ego_to_cam = np.linalg.inv(T)
    cam = pts[1:8:2] @ ego_to_cam[:3, :3].T + ego_to_cam[:3, 3]
    assert np.allclose(cam[:, 2], 3.0)                           # on the z = depth plane
    uv = (cam @ K.T)[:, :2] / cam[:, 2:]
    assert np.allclose(uv, [[0, 0], [160, 0], [160, 90], [0, 90]])
    # far rectangle edges close the loop
    assert np.allclose(pts[8], pts[1]) and np.allclose(pts[15], pts[1])


def test_ego_box_is_the_collision_box():
    obj = ego_box_object()
    g = obj["geometries"][0]
    assert (g["width"], g["height"]) == (EGO_LENGTH, EGO_WIDTH) == (4.084, 1.85)
    m = np.array(obj["object"]["matrix"]).reshape(4, 4).T        # column-major -> row-major
    assert np.isclose(m[0, 3], EGO_FORWARD_SHIFT) and m[0, 3] == 0.5 and m[1, 3] == 0.0


def test_two_panels_side_by_side_one_instanced_mesh_each(rng):
    scene = OccupancyScene(SMOKE, margin=8.0)
    scene.add_panel("ground truth", _occ(rng))
    scene.add_panel("prediction", _occ(rng))
    cmds = scene.commands()
    meshes = [c for c in cmds if c["type"] == "set_object"
              and c["object"]["object"]["type"] == "InstancedMesh"]
    assert len(meshes) == 2
    tf = _by_path(cmds, "set_transform")
    y_gt = tf["/meshcat/rwref/ground_truth"]["matrix"][13]        # column-major ty
    y_pred = tf["/meshcat/rwref/prediction"]["matrix"][13]
    assert np.isclose(y_gt - y_pred, 80.0 + 8.0) and np.isclose(y_gt + y_pred, 0.0)
    assert y_gt > 0                                               # ground truth on the left
    # an ego box per panel, the default camera far enough for the whole row
    assert "/meshcat/rwref/ground_truth/ego" in _by_path(cmds, "set_object")
    props = {(c["path"], c["property"]): c["value"] for c in cmds if c["type"] == "set_property"}
    assert props[("/Grid", "visible")] is False
    pos = props[("/Cameras/default/rotated/<object>", "position")]
    assert pos[0] < 0 and pos[1] > 0 and pos[2] == 0.0             # behind and above, centred


def test_sequence_animates_visibility_one_frame_at_a_time(rng):
    t_frames = 4
    frames = np.stack([_occ(rng) for _ in range(t_frames)])
    scene = OccupancyScene(SMOKE, history=2)
    scene.add_panel("gt", frames)
    scene.add_panel("pred", frames[-1])                             # a static panel stays up
    cmds = scene.commands()
    voxel_paths = [c["path"] for c in cmds if c["type"] == "set_object" and c["path"].endswith("voxels")]
    assert voxel_paths == [f"/meshcat/rwref/gt/frame_{k:03d}/voxels" for k in range(t_frames)] \
        + ["/meshcat/rwref/pred/static/voxels"]
    hidden = {c["path"] for c in cmds if c["type"] == "set_property" and c["property"] == "visible"
              and c["value"] is False and c["path"].startswith("/meshcat")}
    assert hidden == {f"/meshcat/rwref/gt/frame_{k:03d}" for k in range(1, t_frames)}
    (anim,) = [c for c in cmds if c["type"] == "set_animation"]
    assert cmds[-1] is anim                                         # after the objects it animates
    clips = {a["path"]: a["clip"] for a in anim["animations"]}
    assert len(clips) == t_frames
    for time in range(t_frames):
        shown = [p for p, clip in clips.items()
                 if [k["value"] for k in clip["tracks"][0]["keys"] if k["time"] == time] == [True]]
        assert shown == [f"/meshcat/rwref/gt/frame_{time:03d}"]
    clip = clips["/meshcat/rwref/gt/frame_000"]
    assert clip["fps"] == 2.0 and clip["tracks"][0]["name"] == ".visible"
    assert clip["tracks"][0]["type"] == "boolean"
    assert scene.frame_time(0) == -0.5 and scene.frame_time(1) == 0.0 and scene.frame_time(3) == 1.0


def test_masks_and_cameras(rng):
    occ = _occ(rng)
    mask = np.zeros(SMOKE.shape, dtype=np.uint8)
    mask[:10] = 1
    scene = OccupancyScene(SMOKE)
    scene.add_panel("gt", occ, masks=mask)
    K = np.array([[[100.0, 0, 32], [0, 100, 18], [0, 0, 1]]] * 2)
    scene.add_cameras(K, np.stack([np.eye(4)] * 2), (36, 64))
    objs = _by_path(scene.commands(), "set_object")
    assert objs["/meshcat/rwref/gt/static/voxels"]["object"]["object"]["count"] == \
        int(((occ != FREE) & (mask == 1)).sum())
    cam = objs["/meshcat/rwref/gt/cameras/cam_1"]["object"]
    assert cam["object"]["type"] == "LineSegments"
    assert cam["geometries"][0]["data"]["attributes"]["position"]["array"].shape == (48,)


def test_scene_errors(rng):
    scene = OccupancyScene(SMOKE)
    with pytest.raises(ValueError, match="add at least one panel"):
        scene.commands()
    with pytest.raises(ValueError, match="panel 'x'"):
        scene.add_panel("x", np.zeros((3, 3), np.uint8))
    scene.add_panel("a", np.stack([_occ(rng)] * 3))
    with pytest.raises(ValueError, match="has 2 frames but earlier panels have 3"):
        scene.add_panel("b", np.stack([_occ(rng)] * 2))
    with pytest.raises(ValueError, match="already exists"):
        scene.add_panel("a", _occ(rng))
    with pytest.raises(ValueError, match="masks: expected shape"):
        scene.add_panel("c", _occ(rng), masks=np.ones((2, 2, 2), bool))
