"""Table 1, one extra at a time: the markdown table of docs/results.md from the raw files.

    .venv/bin/python docs/results/table1_terms/summarize.py

Reads NAME_seedS.json (``rwref eval learning-curve`` curves with one point, written by
run.sh) and prints, per setting, the val mIoU of each seed (label rule, Occ3D mIoU
inside mask_camera), their mean, the change against the paper's objective (paired by seed), the geometry
IoU, the calibrated threshold and car / driveable-surface IoU.
"""

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ORDER = ["paper", "class_weights", "depth_net", "termination", "sem2d", "warmup", "default",
         "helpful", "no_term", "no_term_mf1", "no_term_mf2", "no_term_mf2_md",
         "no_term_mf2_md_all"]
LABEL = {"paper": "Eq. 7 alone (`--paper-loss`)", "class_weights": "+ class weights (inv_sqrt)",
         "depth_net": "+ L_dn (weight 1)", "termination": "+ L_term (weight 3)",
         "sem2d": "+ L_s2d (weight 1)", "warmup": "+ encoder warm-up (1200 steps)",
         "default": "all of them (the old default, K = 0)",
         "helpful": "class weights + L_s2d + warm-up (no L_dn, no L_term)",
         "no_term": "all but L_term (K = 0)",
         "no_term_mf1": "all but L_term, multi-frame K = 1",
         "no_term_mf2": "all but L_term, multi-frame K = 2",
         "no_term_mf2_md": "**all but L_term, K = 2, + L_md (weight 1) on frame t (the default)**",
         "no_term_mf2_md_all": "all but L_term, K = 2, + L_md on frame t and the neighbours"}
CAR, ROAD = 4, 11


def load():
    runs = {}
    for f in sorted(HERE.glob("*_seed*.json")):
        name, seed = f.stem.rsplit("_seed", 1)
        point = json.loads(f.read_text())["points"]["300"]
        runs.setdefault(name, {})[int(seed)] = point
    return runs


def main() -> int:
    runs = load()
    if "paper" not in runs:
        print("no paper_seed*.json yet", file=sys.stderr)
        return 1
    mean = {n: sum(p["miou"] for p in r.values()) / len(r) for n, r in runs.items()}
    print("| objective | mIoU per seed | mean | vs Eq. 7 | geometry IoU | threshold | car | driveable |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ORDER:
        if name not in runs:
            continue
        r = runs[name]
        seeds = ", ".join(f"{100 * r[s]['miou']:.2f} (s{s})" for s in sorted(r))
        geo = sum(p["iou_geometry"] for p in r.values()) / len(r)
        thr = "/".join(f"{r[s]['threshold']:g}" for s in sorted(r))
        car = sum(p["iou_per_class"][CAR] for p in r.values()) / len(r)
        road = sum(p["iou_per_class"][ROAD] for p in r.values()) / len(r)
        # paired by seed: the seeds both this setting and Eq. 7 alone were run with
        both = sorted(set(r) & set(runs["paper"]))
        delta = "—" if name == "paper" else (f"{100 * sum(r[s]['miou'] - runs['paper'][s]['miou'] for s in both) / len(both):+.2f}" if both else "?")
        print(f"| {LABEL[name]} | {seeds} | {100 * mean[name]:.2f} | {delta} | {100 * geo:.2f} "
              f"| {thr} | {100 * car:.2f} | {100 * road:.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
