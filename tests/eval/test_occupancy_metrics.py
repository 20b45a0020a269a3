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
    per = fc.per_class_iou()[1]
    assert per[3] == 0.0                     # car (class 4 = index 3 of 1..16) missed
    # OccWorld's quirk: a class absent from the ground truth scores 1 even when
    # it is hallucinated (bus, class 3), so one miss costs 1/16 only.
    assert per[2] == 1.0
    assert fc.miou()[1] == pytest.approx(15 / 16)
    assert fc.iou()[1] == 1.0                # binary occupancy is right


def test_bad_labels_are_rejected():
    cm = ConfusionMatrix()
    with pytest.raises(ValueError, match="label 18"):
        cm.update(np.full((1, 1, 1), 18, np.uint8), np.zeros((1, 1, 1), np.uint8))
    with pytest.raises(ValueError, match="shape"):
        cm.update(np.zeros((1, 1, 2), np.uint8), np.zeros((1, 1, 1), np.uint8))
    with pytest.raises(TypeError, match="integer"):
        cm.update(np.zeros((1, 1, 1)), np.zeros((1, 1, 1)))
