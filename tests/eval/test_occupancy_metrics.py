import numpy as np
import pytest

from rwref.eval.occupancy_metrics import ConfusionMatrix, ForecastCounter, occ3d_miou


def test_occ3d_hand_case():
    gt = np.array([0, 1, 1, 17, 4], np.uint8).reshape(1, 1, 5)
    pred = np.array([0, 1, 17, 17, 3], np.uint8).reshape(1, 1, 5)
    cm = ConfusionMatrix()
    cm.update(gt, pred)
    miou, ious = occ3d_miou(cm.conf)
    assert ious[0] == 1.0 and ious[1] == 0.5 and ious[17] == 0.5
    assert ious[4] == 0.0 and ious[3] == 0.0      # car missed, bus hallucinated
    assert np.isnan(ious[2])                       # absent everywhere: left out
    assert miou == pytest.approx((1 + 0.5 + 0 + 0) / 4)  # free (17) not averaged


def test_mask_camera_restricts_and_accumulates_over_samples():
    gt = np.array([[[4, 4]]], np.uint8)
    pred = np.array([[[4, 17]]], np.uint8)
    mask = np.array([[[1, 0]]], np.uint8)
    cm = ConfusionMatrix()
    cm.update(gt, pred, mask)
    assert occ3d_miou(cm.conf)[1][4] == 1.0
    cm.update(gt, pred)   # second sample, no mask: one miss
    assert occ3d_miou(cm.conf)[1][4] == pytest.approx(2 / 3)  # one matrix, not mean of samples


def test_forecast_absent_class_scores_one_and_binary_iou():
    fc = ForecastCounter(steps=2)
    free = np.full((2, 2, 2), 17, np.uint8)
    fc.update(0, free, free)
    assert fc.miou()[0] == 1.0 and fc.iou()[0] == 1.0
    gt = free.copy(); gt[0, 0, 0] = 4
    pred = free.copy(); pred[0, 0, 0] = 3   # occupied but wrong class
    fc.update(1, gt, pred)
    assert fc.classes == tuple(range(17))    # the default: OccWorld's 0..16
    per = fc.per_class_iou()[1]
    assert per[4] == 0.0                     # car (class 4) missed
    # OccWorld's quirk: a class absent from the ground truth scores 1 even when
    # it is hallucinated (bus, class 3), so one miss costs 1/17 only.
    assert per[3] == 1.0
    assert fc.miou()[1] == pytest.approx(16 / 17)
    assert fc.iou()[1] == 1.0                # binary occupancy is right


def _others_case():
    """gt: 2 'others' voxels and 2 cars; pred gets one of each right, the rest free."""
    gt = np.full((1, 2, 4), 17, np.uint8)
    gt[0, 0] = [0, 0, 4, 4]
    pred = np.full_like(gt, 17)
    pred[0, 0] = [0, 17, 4, 17]
    return gt, pred


def test_forecast_classes_switch_counts_others_by_default():
    gt, pred = _others_case()
    # others 1/2, car 1/2, the other 15 classes of 0..16 absent (1)
    default = ForecastCounter(1)
    default.update(0, gt, pred)
    assert default.convention == {"classes": "0-16", "count_free": False, "mask": "none"}
    assert default.miou()[0] == pytest.approx((15 + 0.5 + 0.5) / 17)
    old = ForecastCounter(1, classes="1-16")        # "others" left out: car 1/2 + 15 ones
    old.update(0, gt, pred)
    assert old.classes == tuple(range(1, 17))
    assert old.miou()[0] == pytest.approx((15 + 0.5) / 16)
    # free counted too: 8 voxels, free seen 4, predicted 6, correct 4 -> 4 / (4 + 6 - 4)
    with_free = ForecastCounter(1, count_free=True)
    with_free.update(0, gt, pred)
    assert with_free.classes[-1] == 17
    assert with_free.miou()[0] == pytest.approx((15 + 0.5 + 0.5 + 2 / 3) / 18)
    # the binary IoU does not depend on the class set: 2 of 4 occupied found
    assert default.iou()[0] == old.iou()[0] == with_free.iou()[0] == pytest.approx(0.5)


def test_forecast_mask_switch():
    gt, pred = _others_case()
    mask = np.ones_like(gt)
    mask[0, 0, [1, 3]] = 0                  # the two misses are out of the cameras' view
    none = ForecastCounter(1)
    none.update(0, gt, pred, mask)          # "none" (OccWorld) ignores the mask
    assert none.miou()[0] == pytest.approx(16 / 17)
    cam = ForecastCounter(1, mask="camera")
    cam.update(0, gt, pred, mask)
    assert cam.miou()[0] == 1.0 and cam.iou()[0] == 1.0
    with pytest.raises(ValueError, match="needs mask_camera"):
        cam.update(0, gt, pred)
    with pytest.raises(ValueError, match="classes"):
        ForecastCounter(1, classes="0-17")
    with pytest.raises(ValueError, match="mask"):
        ForecastCounter(1, mask="lidar")


def test_bad_labels_are_rejected():
    cm = ConfusionMatrix()
    with pytest.raises(ValueError, match="label 18"):
        cm.update(np.full((1, 1, 1), 18, np.uint8), np.zeros((1, 1, 1), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        cm.update(np.zeros((1, 1, 2), np.uint8), np.zeros((1, 1, 1), np.uint8))
    with pytest.raises(TypeError, match="integer"):
        cm.update(np.zeros((1, 1, 1)), np.zeros((1, 1, 1)))


def test_geometry_iou_by_hand():
    from rwref.eval.occupancy_metrics import geometry_iou
    conf = np.zeros((18, 18), np.int64)
    conf[0, 3] = 5      # GT occupied, predicted occupied (another class): a geometry TP
    conf[4, 4] = 2      # TP
    conf[2, 17] = 3     # GT occupied, predicted free: FN
    conf[17, 9] = 4     # GT free, predicted occupied: FP
    conf[17, 17] = 100  # free and free: not counted
    assert geometry_iou(conf) == 7 / (7 + 3 + 4)
    empty = np.zeros((18, 18), np.int64)
    empty[17, 17] = 10
    assert np.isnan(geometry_iou(empty)) and geometry_iou(empty, empty=0.0) == 0.0
