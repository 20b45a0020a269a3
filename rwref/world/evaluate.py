"""Forecasting and planning evaluation of a trained world model (paper Tables 2 and 3).

For every validation window (H = 5 history frames, F = 6 future frames):

1. Roll the model out greedily from the history tokens and the observed displacements
   (``rollout.py``; its own tokens and displacements are fed back).
2. Decode the forecast tokens with the frozen tokenizer's decoder (``decoding.py``) and
   score them against the true future occupancy, per future step:
   * OccWorld convention (``ForecastCounter``): dataset-level mIoU and binary IoU, no
     mask, over classes 0..16 by default (``forecast_classes="0-16"``, OccWorld's
     released config; ``"1-16"`` is rwref's earlier reading) — Table 2's numbers;
   * Occ3D convention: one confusion matrix per step inside ``mask_camera``, mIoU =
     nanmean over classes 0..16, and the binary occupied/free IoU inside the mask.
3. Turn the predicted displacements into waypoints in the current ego frame
   (``trajectory.py``) and score planning: L2 (single-step at 1/2/3 s and the ST-P3
   average) and collision rate (single and averaged) against the agents' boxes, with
   ST-P3's unrotated, grid-snapped ego box by default (``collision_box="stp3"``;
   ``"rotated"`` turns the box to each segment's heading, rwref's earlier reading).

Baselines in the same run: Copy&Paste (the last observed true occupancy, repeated) and
constant velocity (the last observed displacement, rotated into the current frame,
repeated along a straight line: the paper's baseline). Two diagnostic rows isolate the
tokenizer's share of the error: "Copy&Paste in token space" decodes the last observed
*tokens* (what a world model that only copied would score), and "tokenizer ceiling"
decodes the *true* future tokens (the best any forecast in this token space can do). We add constant velocity *and*
yaw rate (the last step repeated in each step's own frame, i.e. a circular arc): our
model's waypoints are composed the same way (``trajectory.py``), so this row shows what
the model adds beyond extrapolating the last step. An extra row decodes the *true* future tokens: the tokenizer's own ceiling
for any forecast made in its token space.

``evaluate_run`` (``rwref eval world``) does all of it for a run folder's checkpoint
(``run_files.load_world_model``) and writes the tables as markdown and JSON.

"1s / 2s / 3s" are future steps 2, 4, 6 at 2 Hz. The conventions used are stored in the
results (``results["conventions"]``) and named in every table title; results written
before the switches existed have no such key and used ``LEGACY_CONVENTIONS``.
"""

from __future__ import annotations

import json
import os

import numpy as np

from ..config import get_preset
from ..eval.baselines import constant_velocity
from ..eval.occupancy_metrics import (ConfusionMatrix, ForecastCounter, describe_forecast,
                                      geometry_iou, occ3d_miou)
from ..eval.planning_metrics import (COLLISION_BOXES, collision_metrics, describe_collision_box,
                                         l2_metrics)
from ..eval.paper_tables import WHY_DIFFERENT, paper_forecasting_rows, paper_planning_rows
from ..eval.tables import forecasting_table, planning_table
from ..core.atomic import atomic_write_json, atomic_write_text

from .decoding import decode_frames, load_decoder
from .rollout import rollout
from .run_files import load_world_model
from .tokens_io import TokenSet, check_same_tokenizer
from .trajectory import rotate_into_next_frame, waypoints_from_steps
from .windows import load_sequences

__all__ = ["OccupancyScores", "evaluate_world", "evaluate_run", "format_tables", "conventions_of",
           "SECONDS", "PAPER_CONVENTIONS", "LEGACY_CONVENTIONS"]

SECONDS = (1, 2, 3)          # table columns; step = 2 * seconds at 2 Hz

# What OccWorld's / ST-P3's released evaluation code does: the paper's rows are comparable
# with ours only under these (the defaults).
PAPER_CONVENTIONS = {"forecast": {"classes": "0-16", "count_free": False, "mask": "none"},
                     "collision_box": "stp3"}
# What results files written before the switches used (they carry no "conventions" key).
LEGACY_CONVENTIONS = {"forecast": {"classes": "1-16", "count_free": False, "mask": "none"},
                      "collision_box": "rotated"}


class OccupancyScores:
    """Both conventions' accumulators for one forecast source."""

    def __init__(self, steps: int, classes: str = "0-16", count_free: bool = False):
        self.counter = ForecastCounter(steps, classes=classes, count_free=count_free)
        self.confs = [ConfusionMatrix() for _ in range(steps)]

    def update(self, step: int, gt, pred, mask) -> None:
        self.counter.update(step, gt, pred)
        self.confs[step].update(gt, pred, mask)

    def summary(self) -> dict:
        """{"occworld": {"miou": [..], "iou": [..]}, "occ3d": {"miou": [..], "iou": [..]}} per step."""
        occ3d_m, occ3d_i = [], []
        for c in self.confs:
            occ3d_m.append(occ3d_miou(c.conf)[0])
            occ3d_i.append(geometry_iou(c.conf))
        return {"occworld": {"miou": self.counter.miou().tolist(), "iou": self.counter.iou().tolist()},
                "occ3d": {"miou": occ3d_m, "iou": occ3d_i}}


def _boxes_5(window, k: int) -> np.ndarray:
    """(M, 5) [cx, cy, w, l, yaw] of the agents at future step k (from (A, 7) boxes)."""
    b = window.agent_boxes[k][window.agent_mask[k]]
    return b[:, [0, 1, 3, 4, 6]]


def evaluate_world(model, seqs, sources: dict, batch: int = 4, max_windows: int | None = None,
                   progress: bool = True, forecast_classes: str = "0-16",
                   collision_box: str = "stp3", count_free: bool = False) -> dict:
    """Run the evaluation. ``sources``: {input name: (TokenSet, decoder)}, the first is the
    3D-Occ input (tokens of ground-truth occupancy). ``forecast_classes`` ("0-16" | "1-16")
    and ``count_free`` choose the OccWorld-style mIoU's class set, ``collision_box``
    ("stp3" | "rotated") the ego box (module docstring); the defaults are the paper's.
    Returns a dict of results, with the conventions under "conventions"."""
    from tqdm import tqdm
    conventions = {"forecast": ForecastCounter(1, forecast_classes, count_free).convention,
                   "collision_box": collision_box}       # validates the switches up front
    if collision_box not in COLLISION_BOXES:
        raise ValueError(f"collision_box must be one of {COLLISION_BOXES}, got {collision_box!r}")
    H, F = seqs.history, seqs.future
    if F < 2 * max(SECONDS):
        raise ValueError(f"evaluation needs future >= {2 * max(SECONDS)} frames (3 s at 2 Hz), "
                         f"the windows have future={F}")
    n = len(seqs) if max_windows is None else min(len(seqs), max_windows)
    names = list(sources)
    scores = {name: OccupancyScores(F, forecast_classes, count_free)
              for name in names + ["copy", "oracle", "token_copy"]}
    plans = {name: [] for name in names}
    plans["cv"], plans["cvyaw"], gt_plan, boxes = [], [], [], []
    for s in tqdm(range(0, n, batch), disable=not progress, desc="eval world"):
        wins = [seqs[i] for i in range(s, min(s + batch, n))]
        disp = np.stack([np.where(w.step_valid[:H, None], w.step_displacement[:H], 0.0)
                         for w in wins])                               # (B, H, 2)
        for w in wins:
            gt_plan.append(w.future_waypoints)
            boxes.append([_boxes_5(w, k) for k in range(F)])
            for k in range(F):
                scores["copy"].update(k, w.occ[H + k], w.occ[H - 1], w.mask_camera[H + k])
        last = rotate_into_next_frame(disp[:, H - 1], np.stack([w.step_yaw[H - 1] for w in wins]))
        plans["cv"].append(constant_velocity(last, F))
        plans["cvyaw"].append(waypoints_from_steps(np.repeat(disp[:, H - 1:H], F, axis=1)))
        for name in names:
            tokens, decoder = sources[name]
            idx = np.stack([tokens.frames(w.sample_tokens[:H]) for w in wins]).astype(np.int64)
            r = rollout(model, idx, disp, F)
            plans[name].append(waypoints_from_steps(r.disp))
            pred = decode_frames(decoder, r.indices.reshape((-1,) + r.indices.shape[2:]))
            pred = pred.reshape((len(wins), F) + pred.shape[1:])
            for b, w in enumerate(wins):
                for k in range(F):
                    scores[name].update(k, w.occ[H + k], pred[b, k], w.mask_camera[H + k])
            if name == names[0]:
                true = np.stack([tokens.frames(w.sample_tokens[H:]) for w in wins]).astype(np.int64)
                rec = decode_frames(decoder, true.reshape((-1,) + true.shape[2:]))
                rec = rec.reshape((len(wins), F) + rec.shape[1:])
                last = decode_frames(decoder, idx[:, H - 1])
                for b, w in enumerate(wins):
                    for k in range(F):
                        scores["oracle"].update(k, w.occ[H + k], rec[b, k], w.mask_camera[H + k])
                        scores["token_copy"].update(k, w.occ[H + k], last[b], w.mask_camera[H + k])
    gt = np.stack(gt_plan)
    planning = {}
    for name in list(names) + ["cv", "cvyaw"]:
        pred = np.concatenate(plans[name])
        planning[name] = {"l2": l2_metrics(pred, gt, steps=tuple(2 * s for s in SECONDS)),
                          "collision": collision_metrics(pred, gt, boxes,
                                                         steps=tuple(2 * s for s in SECONDS),
                                                         box=collision_box)}
    return {"windows": n, "history": H, "future": F, "inputs": names, "conventions": conventions,
            "forecast": {k: v.summary() for k, v in scores.items()}, "planning": planning}


def _at_seconds(per_step: list) -> dict:
    return {s: per_step[2 * s - 1] for s in SECONDS}


def _at_step(values: dict, step: int):
    """values[step]; results read back from their JSON file have the step as a string."""
    return values[step] if step in values else values[str(step)]


def conventions_of(results: dict) -> dict:
    """The conventions ``results`` were computed with (``LEGACY_CONVENTIONS`` for files
    written before they were stored)."""
    return results.get("conventions", LEGACY_CONVENTIONS)


def _notes_against_paper(conv: dict) -> dict:
    """{"forecast": [..], "planning": [..]}: a line under the table for each switch that
    differs from the paper's, since the paper's rows stand in that table all the same."""
    notes = {"forecast": [], "planning": []}
    if conv["forecast"] != PAPER_CONVENTIONS["forecast"]:
        notes["forecast"].append(
            "Not the paper's convention: the paper's rows follow OccWorld's released code "
            "(no mask, classes 0..16); ours here: " + describe_forecast(conv["forecast"]) + ".")
    if conv["collision_box"] != PAPER_CONVENTIONS["collision_box"]:
        notes["planning"].append(
            "Not the paper's convention: the paper's rows follow ST-P3's released code "
            "(an unrotated ego box snapped to the grid); ours here: " + describe_collision_box(conv["collision_box"]) + ".")
    return notes


def format_tables(results: dict, input_labels: dict) -> str:
    """Markdown in the layout of Tables 2 and 3. ``input_labels``: source name -> row label.

    ``results`` is what ``evaluate_world`` returns, or the same read back from the
    JSON file ``rwref eval world`` writes (also one written before the conventions were
    stored: its tables are titled with ``LEGACY_CONVENTIONS``)."""
    names = results["inputs"]
    conv = conventions_of(results)
    notes = _notes_against_paper(conv)
    box = describe_collision_box(conv["collision_box"])
    out = [f"# World model evaluation ({results['windows']} windows, {results['history']} history "
           f"-> {results['future']} future frames at 2 Hz)", ""]
    for key, title in (("occworld", "Table 2: 4D occupancy forecasting (OccWorld convention: "
                                    + describe_forecast(conv["forecast"]) + ")"),
                       ("occ3d", "Table 2, Occ3D convention (inside mask_camera, nanmean over "
                                 "classes 0..16)")):
        rows = []
        f = results["forecast"]
        rows.append({"method": "Copy&Paste", "input": "3D-Occ", "aux": "None",
                     "miou": _at_seconds(f["copy"][key]["miou"]),
                     "iou": _at_seconds(f["copy"][key]["iou"])})
        for name in names:
            rows.append({"method": "rwref world model", "input": input_labels.get(name, name),
                         "aux": "None", "miou": _at_seconds(f[name][key]["miou"]),
                         "iou": _at_seconds(f[name][key]["iou"])})
        rows.append({"method": "(Copy&Paste in token space: last tokens, decoded)",
                     "input": "3D-Occ", "aux": "-",
                     "miou": _at_seconds(f["token_copy"][key]["miou"]),
                     "iou": _at_seconds(f["token_copy"][key]["iou"])})
        rows.append({"method": "(tokenizer ceiling: true future tokens)", "input": "3D-Occ",
                     "aux": "-", "miou": _at_seconds(f["oracle"][key]["miou"]),
                     "iou": _at_seconds(f["oracle"][key]["iou"])})
        if key == "occworld":           # the paper's convention: its rows can stand here
            rows += paper_forecasting_rows()
        out += [f"## {title}", "", forecasting_table(rows), ""]
        if key == "occworld" and notes["forecast"]:
            out += notes["forecast"] + [""]
    for key, title in (("single", f"Table 3: motion planning, single-step L2 / collision at t "
                                  f"({box}; a step counts where the GT box is clear)"),
                       ("stp3", f"Table 3, ST-P3 convention (L2 and collision averaged over the "
                                f"waypoints up to t; {box})")):
        rows = []
        p = results["planning"]
        for name, label, inp in [("cv", "Constant velocity", "-"),
                                 ("cvyaw", "Constant velocity + yaw rate", "-")] + \
                [(n, "rwref world model", input_labels.get(n, n)) for n in names]:
            rows.append({"method": label, "input": inp, "aux": "None",
                         "l2": {s: _at_step(p[name]["l2"][key], 2 * s) for s in SECONDS},
                         "collision": {s: _at_step(p[name]["collision"][key], 2 * s)
                                       for s in SECONDS}})
        if key == "single":             # what the paper's Table 3 quotes (DESIGN.md §4)
            rows += paper_planning_rows()
        out += [f"## {title}", "", planning_table(rows, convention=key), ""]
        if key == "single" and notes["planning"]:
            out += notes["planning"] + [""]
    out += [WHY_DIFFERENT, ""]
    return "\n".join(out)


def evaluate_run(checkpoint, tokens_dir, data_dir, out_md, camera_tokens_dir=None,
                 vae_checkpoint=None, split: str = "val", max_windows: int | None = None,
                 batch: int = 4, progress: bool = True, decoder=None,
                 forecast_classes: str = "0-16", collision_box: str = "stp3") -> dict:
    """Tables 2 and 3 for a trained model; writes ``out_md`` and ``out_md``.json.
    ``forecast_classes`` / ``collision_box``: the metric switches of ``evaluate_world``."""
    from ..data.dataset import TinyDataset
    tokens = TokenSet.load(tokens_dir)
    model, meta = load_world_model(checkpoint, tokens)
    preset = get_preset(meta["preset"])
    tokens.check_preset(meta["preset"])
    dec = decoder if decoder is not None else load_decoder(tokens, vae_checkpoint)
    sources = {"3d-occ": (tokens, dec)}
    labels = {"3d-occ": "3D-Occ"}
    if camera_tokens_dir is not None:
        cam = TokenSet.load(camera_tokens_dir)
        check_same_tokenizer(tokens.fingerprint(), cam.fingerprint(), f"token folder {tokens_dir}",
                             f"camera token folder {camera_tokens_dir}")
        sources["camera"] = (cam, dec)
        labels["camera"] = "Camera"
    seqs = load_sequences(TinyDataset(data_dir, preset, split), meta["window_history"],
                          meta["window_future"])
    results = evaluate_world(model, seqs, sources, batch=batch, max_windows=max_windows,
                             progress=progress, forecast_classes=forecast_classes,
                             collision_box=collision_box)
    results["checkpoint"] = os.path.abspath(checkpoint)
    results["split"] = split
    text = format_tables(results, labels)
    atomic_write_text(out_md, text + "\n")
    atomic_write_json(os.path.splitext(out_md)[0] + ".json", json.loads(json.dumps(results)))
    return results
