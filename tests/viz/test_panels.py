import os

import numpy as np
import pytest

from rwref.data.classes import OCC3D_PALETTE
from rwref.viz import panels
from rwref.viz.panels import occupancy_panels, write_png


def _grids():
    gt = np.full((4, 5, 2), 17, np.uint8)
    gt[:, :, 0] = 11
    pred = gt.copy()
    pred[1, 1, 1] = 4
    return gt, pred


def test_panels_layout_and_mask():
    gt, pred = _grids()
    img = occupancy_panels({"gt": gt, "pred": pred}, scale=2, height_exaggeration=3)
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    # two columns of 5 * 2 px (the BEV's width is Y) plus three gaps
    assert img.shape[1] == 2 * 10 + 3 * panels.GAP
    # first column's BEV starts under the title strip: the ego's forward (+x) is up, so the
    # top-left pixel is voxel column (X - 1, Y - 1), road
    y0, x0 = panels.TITLE_H, panels.GAP
    assert np.array_equal(img[y0, x0], OCC3D_PALETTE[11])
    # in the prediction's BEV the car at (x=1, y=1) is drawn at row X-1-1, column Y-1-1
    x1 = x0 + 10 + panels.GAP
    assert np.array_equal(img[y0 + 2 * 2, x1 + 3 * 2], OCC3D_PALETTE[4])
    # masked out, the car is free: the column is road again
    mask = np.ones(gt.shape, bool)
    mask[1, 1, 1] = False
    masked = occupancy_panels({"gt": gt, "pred": pred}, mask=mask, scale=2,
                              height_exaggeration=3)
    assert np.array_equal(masked[y0 + 4, x1 + 6], OCC3D_PALETTE[11])


def test_panels_bad_input():
    gt, pred = _grids()
    with pytest.raises(ValueError, match="no grid"):
        occupancy_panels({})
    with pytest.raises(ValueError, match="pred"):
        occupancy_panels({"gt": gt, "pred": pred[:, :4]})
    with pytest.raises(ValueError, match="mask"):
        occupancy_panels({"gt": gt}, mask=np.full(gt.shape, 2, np.uint8))
    with pytest.raises(ValueError, match="mask"):
        occupancy_panels({"gt": gt}, mask=np.ones(gt.shape[:2], bool))
    # Occ3D's uint8 0/1 masks are taken as they are stored
    as_uint8 = occupancy_panels({"gt": gt}, mask=np.ones(gt.shape, np.uint8))
    assert np.array_equal(as_uint8, occupancy_panels({"gt": gt}, mask=np.ones(gt.shape, bool)))
    with pytest.raises(ValueError, match="scale"):
        occupancy_panels({"gt": gt}, scale=0)


def test_write_png_round_trip_and_no_partial_file(tmp_path):
    import cv2
    gt, pred = _grids()
    img = occupancy_panels({"gt": gt, "pred": pred})
    out = tmp_path / "views.png"
    write_png(out, img)
    back = cv2.imread(str(out), cv2.IMREAD_COLOR)[..., ::-1]
    assert np.array_equal(back, img)
    with pytest.raises(ValueError, match="RGB uint8"):
        write_png(tmp_path / "bad.png", img.astype(np.float32))
    assert sorted(os.listdir(tmp_path)) == ["views.png"]


def test_view_panels_cli(tmp_path, capsys):
    from rwref.cli import main
    gt, pred = _grids()
    gt = np.full((200, 200, 16), 17, np.uint8)
    gt[:, :, 0] = 11
    pred = gt.copy()
    pred[100:104, 100:102, 1:3] = 4
    mask = np.ones(gt.shape, bool)
    np.savez(tmp_path / "gt.npz", semantics=gt, mask_camera=mask, mask_lidar=mask)
    np.savez(tmp_path / "pred.npz", semantics=pred)
    out = tmp_path / "v.png"
    assert main(["view", "panels", str(tmp_path / "gt.npz"), "--pred",
                 f"model={tmp_path / 'pred.npz'}", "--out", str(out), "--scale", "1"]) == 0
    assert out.is_file() and "wrote" in capsys.readouterr().out
    meta_path = tmp_path / "v.json"
    assert main(["view", "panels", str(tmp_path / "gt.npz"), "--pred",
                 f"model={tmp_path / 'pred.npz'}", "--out", str(out), "--scale", "1",
                 "--y-band", "90:110", "--json", str(meta_path)]) == 0
    import cv2
    import json
    meta = json.loads(meta_path.read_text())
    assert meta["columns"] == ["ground truth", "model"] and meta["y_band"] == [90, 110]
    assert meta["size_hw"] == list(cv2.imread(str(out)).shape[:2])
    # bad input: a malformed --pred, an output that is an input, a missing mask
    assert main(["view", "panels", str(tmp_path / "gt.npz"), "--pred", "nopath",
                 "--out", str(out)]) == 2
    assert "NAME=PATH" in capsys.readouterr().err
    assert main(["view", "panels", str(tmp_path / "gt.npz"), "--out",
                 str(tmp_path / "gt.npz")]) == 2
    assert "is an input" in capsys.readouterr().err
    assert main(["view", "panels", str(tmp_path / "pred.npz"), "--out", str(out)]) == 2
    assert "mask_camera" in capsys.readouterr().err
    assert main(["view", "panels", str(tmp_path / "gt.npz"), "--y-band", "5",
                 "--out", str(out)]) == 2
    assert "LO:HI" in capsys.readouterr().err
