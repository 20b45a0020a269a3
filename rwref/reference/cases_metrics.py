"""Reference cases of the evaluation metrics (DESIGN.md §4), one per convention switch.

Tiny hand-made grids and trajectories where every switch changes the answer; the
expected values are fractions a reader can check by hand (``tests/eval/test_metric_cases.py``
does, without calling the metrics). Metrics have no gradients, so the cases hold
``input.*``, numbered ``intermediate.*`` and ``output.*`` only. Class grids, masks, flags
and pixel indices are stored as float64 (exact small integers).

* ``metric_forecast_miou``: the OccWorld-style forecast mIoU of a 2-step forecast on a
  4 x 4 x 2 grid, where "others" (0) is present at step 0 and absent at step 1 (but
  predicted there: it still scores 1). Outputs for the class sets 0..16 (OccWorld's
  config, the default) and 1..16, 0..16 with free averaged too, 0..16 inside
  ``mask_camera``, and the binary IoU with and without the mask.
* ``metric_occ3d_miou``: one confusion matrix over two 2 x 2 x 2 samples, nanmean of the
  IoU of classes 0..16, inside ``mask_camera`` and over every voxel.
* ``metric_l2``: the L2 error at 1/2/3 s of two 6-step trajectories, at the moment
  ("single") and ST-P3's average over the waypoints up to t ("stp3").
* ``metric_collision``: two samples of a left curve, agents at 2 steps: ST-P3's
  unrotated, grid-snapped ego box and the heading-rotated box disagree; at step 1 the
  ground truth's box collides too, so that step is not charged under either box.
"""

from __future__ import annotations

import numpy as np

from ..eval.occupancy_metrics import ConfusionMatrix, ForecastCounter, occ3d_miou
from ..eval.planning_metrics import (box_hits, collision_metrics, headings_from_waypoints,
                                         l2_errors, l2_metrics, rasterize_boxes,
                                         stp3_box_offsets, stp3_ego_pixels, stp3_rasterize_boxes)

from .registry import case_arrays, register

FREE = 17


def _grid(labels: dict, shape=(4, 4, 2)) -> np.ndarray:
    """A free grid with ``labels`` {flat voxel index: class} (C order of ``shape``)."""
    g = np.full(int(np.prod(shape)), FREE, np.uint8)
    for i, c in labels.items():
        g[i] = c
    return g.reshape(shape)


def forecast_grids():
    """(gt, pred, mask_camera), each (2, 4, 4, 2): the 2-step forecast of the case."""
    gt = np.stack([_grid({0: 0, 1: 0, 2: 4, 3: 4, 4: 4, **{i: 11 for i in range(5, 10)}}),
                   _grid({**{i: 4 for i in range(0, 4)}, **{i: 11 for i in range(4, 8)}})])
    pred = np.stack([
        # step 0: one "others" voxel labelled car, one car missed, one false drivable voxel
        _grid({0: 0, 1: 4, 2: 4, 3: 4, **{i: 11 for i in range(5, 11)}}),
        # step 1: "others" hallucinated where gt has a car, one car missed, one false drivable
        _grid({0: 4, 1: 4, 2: 0, **{i: 11 for i in range(4, 9)}})])
    mask = np.ones_like(gt)
    mask.reshape(2, -1)[0, [1, 10]] = 0                  # the camera does not see these
    mask.reshape(2, -1)[1, [2, 3]] = 0
    return gt, pred, mask


@register("metric_forecast_miou", eqs=[], seed=0,
          description="OccWorld-style forecast mIoU: classes 0..16 vs 1..16, free, mask_camera")
def metric_forecast_miou_case(rng: np.random.Generator) -> dict:
    gt, pred, mask = forecast_grids()
    # every class's counts, from which each convention picks its set
    full = ForecastCounter(2, classes="0-16", count_free=True)
    outputs = {}
    variants = {"miou_classes_0_16": dict(classes="0-16"),
                "miou_classes_1_16": dict(classes="1-16"),
                "miou_classes_0_16_with_free": dict(classes="0-16", count_free=True),
                "miou_classes_0_16_mask_camera": dict(classes="0-16", mask="camera")}
    counters = {k: ForecastCounter(2, **v) for k, v in variants.items()}
    for t in range(2):
        full.update(t, gt[t], pred[t])
        for c in counters.values():
            c.update(t, gt[t], pred[t], mask[t])
    for k, c in counters.items():
        outputs[k] = c.miou()
    outputs["iou"] = counters["miou_classes_0_16"].iou()
    outputs["iou_mask_camera"] = counters["miou_classes_0_16_mask_camera"].iou()
    return case_arrays(
        inputs={"gt": gt.astype(np.float64), "pred": pred.astype(np.float64),
                "mask_camera": mask.astype(np.float64)},
        intermediates=[("seen", full.seen.astype(np.float64)),          # (2, 18), no mask
                       ("positive", full.positive.astype(np.float64)),
                       ("correct", full.correct.astype(np.float64)),
                       ("per_class_iou", full.per_class_iou())],        # absent class = 1
        outputs=outputs)


def occ3d_samples():
    """(gt, pred, mask_camera), each (2, 2, 2, 2): two samples of the Occ3D case."""
    gt = np.array([[0, 0, 4, 4, 11, 17, 17, 17], [4, 11, 11, 17, 17, 17, 17, 9]], np.uint8)
    pred = np.array([[0, 4, 4, 17, 11, 11, 17, 17], [4, 11, 17, 17, 0, 17, 17, 17]], np.uint8)
    mask = np.array([[1, 1, 1, 1, 1, 0, 1, 1], [1, 1, 1, 1, 0, 1, 1, 0]], np.uint8)
    return gt.reshape(2, 2, 2, 2), pred.reshape(2, 2, 2, 2), mask.reshape(2, 2, 2, 2)


@register("metric_occ3d_miou", eqs=[], seed=0,
          description="Occ3D mIoU: one confusion matrix, nanmean over 0..16, with/without mask")
def metric_occ3d_miou_case(rng: np.random.Generator) -> dict:
    gt, pred, mask = occ3d_samples()
    masked, every = ConfusionMatrix(), ConfusionMatrix()
    for s in range(len(gt)):
        masked.update(gt[s], pred[s], mask[s])
        every.update(gt[s], pred[s])
    m_masked, iou_masked = occ3d_miou(masked.conf)
    m_every, iou_every = occ3d_miou(every.conf)
    return case_arrays(
        inputs={"gt": gt.astype(np.float64), "pred": pred.astype(np.float64),
                "mask_camera": mask.astype(np.float64)},
        intermediates=[("confusion_mask_camera", masked.conf.astype(np.float64)),  # [gt, pred]
                       ("confusion_no_mask", every.conf.astype(np.float64))],
        outputs={"per_class_iou_mask_camera": iou_masked, "miou_mask_camera": np.array(m_masked),
                 "per_class_iou_no_mask": iou_every, "miou_no_mask": np.array(m_every)})


def l2_trajectories():
    """(pred, gt), each (2, 6, 2): errors 0, .5, 1, 1, 2, 3 and .5, .5, 2.5, 5, 0, 10 m."""
    k = np.arange(1, 7)[:, None]
    gt = np.stack([k * np.array([2.5, 0.0]), k * np.array([2.0, 0.5])])
    err = np.array([[[0, 0], [0.3, 0.4], [0, 1], [0.6, 0.8], [1.2, 1.6], [0, 3]],
                    [[0.5, 0], [0, -0.5], [1.5, 2], [-3, -4], [0, 0], [6, 8]]])
    return gt + err, gt


@register("metric_l2", eqs=[], seed=0,
          description="planning L2 at 1/2/3 s: single moment vs ST-P3 cumulative average")
def metric_l2_case(rng: np.random.Generator) -> dict:
    pred, gt = l2_trajectories()
    m = l2_metrics(pred, gt, steps=(2, 4, 6))
    return case_arrays(
        inputs={"pred": pred, "gt": gt},
        intermediates=[("errors", l2_errors(pred, gt))],                 # (S, T)
        outputs={"l2_single": np.array([m["single"][t] for t in (2, 4, 6)]),
                 "l2_stp3": np.array([m["stp3"][t] for t in (2, 4, 6)])})


# [cx, cy, w, l, yaw]: A ahead of the curve's 2nd waypoint (only the unrotated box reaches
# it), B on the rotated box's left front (only the rotated box reaches it), C across the
# path at step 1 (the planned and the ground-truth boxes both hit it).
AGENT_A = [7.2, 2.6, 0.8, 1.2, 0.0]
AGENT_B = [6.0, 4.9, 0.8, 0.8, 0.0]
AGENT_C = [4.0, 0.0, 1.0, 1.0, 0.0]


def collision_scene():
    """(pred, gt, agent_boxes (S, T, 2, 5), agent_mask (S, T, 2)) of the collision case."""
    pred = np.array([[[3.0, 0.5], [5.0, 3.0]]] * 2)                # a left curve
    gt = np.array([[[3.0, -0.5], [6.0, -5.0]]] * 2)                # the expert turns right
    boxes = np.zeros((2, 2, 2, 5))
    mask = np.zeros((2, 2, 2))
    boxes[0, 1, 0], mask[0, 1, 0] = AGENT_A, 1
    boxes[1, 0, 0], mask[1, 0, 0] = AGENT_C, 1
    boxes[1, 1, 0], mask[1, 1, 0] = AGENT_A, 1
    boxes[1, 1, 1], mask[1, 1, 1] = AGENT_B, 1
    return pred, gt, boxes, mask


@register("metric_collision", eqs=[], seed=0,
          description="collision rate: ST-P3 unrotated grid-snapped ego box vs rotated box")
def metric_collision_case(rng: np.random.Generator) -> dict:
    pred, gt, boxes, mask = collision_scene()
    S, T = mask.shape[:2]
    agents = [[boxes[s, t][mask[s, t] > 0] for t in range(T)] for s in range(S)]
    inter = [("stp3_box_offsets", stp3_box_offsets().astype(np.float64))]  # (32, 2) (row, col)
    for name, traj in (("pred", pred), ("gt", gt)):
        px = np.array([[np.stack(stp3_ego_pixels(*traj[s, t]), axis=1) for t in range(T)]
                       for s in range(S)])
        inter.append((f"stp3_{name}_pixels", px.astype(np.float64)))     # (S, T, 32, 2)
    inter.append(("stp3_agent_pixel_count", np.array(
        [[stp3_rasterize_boxes(agents[s][t]).sum() for t in range(T)] for s in range(S)], float)))
    inter.append(("rotated_pred_heading", headings_from_waypoints(pred)))
    inter.append(("rotated_gt_heading", headings_from_waypoints(gt)))
    inter.append(("rotated_agent_cell_count", np.array(
        [[rasterize_boxes(agents[s][t]).sum() for t in range(T)] for s in range(S)], float)))
    outputs = {}
    for box in ("stp3", "rotated"):
        hit_pred, hit_gt = box_hits([pred, gt], agents, box)
        inter += [(f"{box}_hit_pred", hit_pred.astype(np.float64)),
                  (f"{box}_hit_gt", hit_gt.astype(np.float64))]
        m = collision_metrics(pred, gt, agents, steps=(1, 2), box=box)
        outputs[f"collision_{box}"] = (hit_pred & ~hit_gt).astype(np.float64)
        outputs[f"rate_single_{box}"] = np.array([m["single"][t] for t in (1, 2)])
        outputs[f"rate_stp3_{box}"] = np.array([m["stp3"][t] for t in (1, 2)])
    return case_arrays(inputs={"pred": pred, "gt": gt, "agent_boxes": boxes, "agent_mask": mask},
                       intermediates=inter, outputs=outputs)
