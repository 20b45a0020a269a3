"""Optional: the official nuScenes devkit reads what our writer wrote.

The devkit pins numpy<2, so it lives in its own interpreter. Point
``RWREF_DEVKIT_PYTHON`` at a python that has it, e.g.

    python -m venv /work/devkit-venv && /work/devkit-venv/bin/pip install nuscenes-devkit
    RWREF_DEVKIT_PYTHON=/work/devkit-venv/bin/python python -m pytest tests/data/test_devkit_optional.py

Without the variable the test is skipped.
"""

import importlib.util
import json
import os
import subprocess
import textwrap

import numpy as np
import pytest

from rwref.data.nuscenes_tables import NuScenesDB
from rwref.data.pointcloud import read_labelled_points
from rwref.data.transforms import yaw_from_quat

DEVKIT_PYTHON = os.environ.get("RWREF_DEVKIT_PYTHON")

SCRIPT = textwrap.dedent("""
    import json, sys
    import numpy as np
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.data_classes import LidarPointCloud
    from nuscenes.utils.data_io import load_bin_file

    root, version, out = sys.argv[1:4]
    nusc = NuScenes(version=version, dataroot=root, verbose=False)
    res = {"scenes": [s["name"] for s in nusc.scene], "samples": {}}
    for sample in nusc.sample:
        r = {}
        for ch, sd_token in sample["data"].items():
            path, boxes, K = nusc.get_sample_data(sd_token)
            r[ch] = {"path": path, "K": None if K is None else K.tolist(),
                     "n_boxes": len(boxes)}
        lid = sample["data"]["LIDAR_TOP"]
        path = nusc.get_sample_data_path(lid)
        pc = LidarPointCloud.from_file(path)
        seg = load_bin_file(root + "/" + nusc.get("lidarseg", lid)["filename"])
        r["lidar_points"] = int(pc.points.shape[1])
        r["lidar_first_xyz"] = pc.points[:3, 0].tolist()
        r["lidarseg_count"] = int(seg.shape[0])
        r["lidarseg_sum"] = int(seg.astype(np.int64).sum())
        # boxes in the global frame, straight from the annotations
        r["boxes"] = sorted([[b.name, *b.center.tolist(), *b.wlh.tolist(),
                              float(b.orientation.yaw_pitch_roll[0])]
                             for b in map(nusc.get_box, sample["anns"])])
        res["samples"][sample["token"]] = r
    res["lidarseg_names"] = {str(k): v for k, v in nusc.lidarseg_idx2name_mapping.items()}
    json.dump(res, open(out, "w"))
""")


needs_devkit = pytest.mark.skipif(not DEVKIT_PYTHON, reason="set RWREF_DEVKIT_PYTHON to a "
                                  "python with nuscenes-devkit to run this cross-check")


@needs_devkit
def test_devkit_reads_our_dataset(handmade_root, tmp_path):
    _check_with_devkit(handmade_root, tmp_path)


@needs_devkit
@pytest.mark.skipif(importlib.util.find_spec("rwref.data.synth.generate") is None,
                    reason="the synthetic world is not available")
def test_devkit_reads_the_synthetic_world(tmp_path):
    from dataclasses import replace

    from rwref.config import get_preset
    from rwref.data.synth.generate import generate_scene
    from rwref.data.writers import write_dataset
    preset = get_preset("smoke")
    preset = replace(preset, data=replace(preset.data, keyframes_per_scene=3))
    recs = [generate_scene(preset, 0, k) for k in range(2)]
    root = write_dataset(recs, tmp_path / "synth", split={"train": [recs[0].name],
                                                           "val": [recs[1].name]})
    _check_with_devkit(root, tmp_path)


def _check_with_devkit(root, tmp_path):
    script, out = tmp_path / "check.py", tmp_path / "out.json"
    script.write_text(SCRIPT)
    proc = subprocess.run([DEVKIT_PYTHON, str(script), root, "v1.0-mini", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads(out.read_text())
    db = NuScenesDB(root)
    assert res["scenes"] == [s.name for s in db.scenes]
    assert len(res["samples"]) == len(db.tables["sample"])
    for tok, r in res["samples"].items():
        for ch in ("CAM_FRONT", "CAM_BACK_LEFT", "LIDAR_TOP"):
            sd = db.sample_data_for(tok, ch)
            assert os.path.samefile(r[ch]["path"], db.path(sd))
        np.testing.assert_allclose(r["CAM_FRONT"]["K"], db.camera_intrinsic(
            db.sample_data_for(tok, "CAM_FRONT")))
        lid = db.sample_data_for(tok, "LIDAR_TOP")
        pts, labels = read_labelled_points(db.path(lid), db.lidarseg_path(lid.token))
        assert r["lidar_points"] == r["lidarseg_count"] == pts.shape[0]
        np.testing.assert_allclose(r["lidar_first_xyz"], pts[0, :3], rtol=1e-6)
        assert r["lidarseg_sum"] == int(labels.astype(np.int64).sum())
        ours = sorted([[db.category_of(a).name, *a.translation, *a.size, yaw_from_quat(a.rotation)]
                       for a in db.sample_annotations(tok)])
        assert [b[0] for b in r["boxes"]] == [b[0] for b in ours]
        np.testing.assert_allclose([b[1:] for b in r["boxes"]], [b[1:] for b in ours], atol=1e-9)
        assert r["LIDAR_TOP"]["n_boxes"] == len(ours)
    names = {int(k): v for k, v in res["lidarseg_names"].items()}
    assert names == {c.index: c.name for c in db.tables["category"]}
