"""Where the predicted voxels are wrong, height layer by height layer, and what the
mIoU would be with every prediction above a height set free (docs/results.md, "Looking
at it"). A diagnostic of a label set against the Occ3D ground truth of one split (0.4 m
grid, inside mask_camera, the Table 1 score); it uses the ground truth, so it explains a
score and chooses nothing. Run from the repository root:

    .venv/bin/python docs/results/img2occ_views/layers.py PRED_DIR [DATA] [SPLIT] [OUT_JSON]

PRED_DIR holds gts/<scene>/<token>/labels.npz (`rwref labels generate --out PRED_DIR`).
"""

import os
import sys

import numpy as np

from rwref.core.atomic import atomic_write_json
from rwref.data.occ3d import read_annotations, read_labels_npz
from rwref.eval.occupancy_metrics import occ3d_miou

FREE = 17
Z_BOTTOM, VOXEL = -1.0, 0.4        # Occ3D: z from -1 m in 0.4 m layers
CUTS = (16, 12, 10, 8)             # keep layers below this index (16 = all of them)


def main(pred, data="tiny_data/generated/tiny", split="val", out=None) -> int:
    ann = read_annotations(os.path.join(data, "annotations.json"))
    scenes = ann[f"{split}_split"]
    tp, fp, fn = np.zeros(16, np.int64), np.zeros(16, np.int64), np.zeros(16, np.int64)
    confs = {cut: np.zeros((18, 18), np.int64) for cut in CUTS}
    samples = 0
    for scene in scenes:
        for token in ann["scene_infos"][scene]:
            rel = os.path.join("gts", scene, token, "labels.npz")
            gt = read_labels_npz(os.path.join(data, rel))
            pr = read_labels_npz(os.path.join(pred, rel))
            m = gt.mask_camera.astype(bool)
            g, p = gt.semantics, pr.semantics
            occupied = (g != FREE) & m
            tp += ((g == p) & occupied).sum((0, 1))
            fp += ((p != FREE) & m & (p != g)).sum((0, 1))
            fn += (occupied & (p != g)).sum((0, 1))
            for cut, conf in confs.items():
                cut_pred = p.copy()
                cut_pred[:, :, cut:] = FREE
                np.add.at(conf, (g[m], cut_pred[m]), 1)
            samples += 1
    if samples == 0:
        raise SystemExit(f"layers.py: the {split} split of {data} has no samples")
    print(f"{pred} against {data}, {split} ({samples} samples), inside mask_camera")
    layers = []
    for z in range(16):
        centre = Z_BOTTOM + VOXEL * (z + 0.5)
        layers.append({"z": z, "centre_m": centre, "tp": int(tp[z]), "fp": int(fp[z]),
                       "fn": int(fn[z])})
        print(f"  layer {z:2d} ({centre:4.1f} m): true positives {tp[z]:8d}  "
              f"false positives {fp[z]:8d}  false negatives {fn[z]:8d}")
    cuts = {}
    for cut, conf in confs.items():
        miou, _ = occ3d_miou(conf)
        top = Z_BOTTOM + VOXEL * cut
        cuts[f"{top:.1f}"] = 100 * float(miou)
        print(f"  predictions above {top:4.1f} m set free: mIoU {100 * miou:.2f}")
    if out:
        atomic_write_json(out, {"pred": pred, "split": split, "samples": samples,
                                "layers": layers, "miou_with_free_above_m": cuts})
    return 0


if __name__ == "__main__":
    raise SystemExit(main(*sys.argv[1:]))
