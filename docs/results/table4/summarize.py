"""Table 4 with forecasting (issue 20 item 4) from runs/table4: one row per tokenizer setting.

Usage: python docs/results/table4/summarize.py [RUN_DIR] [SPLIT]   (defaults runs/table4 test)
Reads vae_<name>_<split>.json (`rwref eval vae --out`) and eval_<name>_<split>.json
(`rwref eval world --out-md`, the .json beside it). Prints the markdown table and writes
table4_<split>.json beside the inputs.
"""
import json
import os
import sys

import numpy as np

R = sys.argv[1] if len(sys.argv) > 1 else "runs/table4"
SPLIT = sys.argv[2] if len(sys.argv) > 2 else "test"
SETTINGS = [  # name, (latent side, channels, K), the paper's row it stands for
    ("base", (25, 32, 128), "(50², 128, 512) base"),
    ("k64", (25, 32, 64), "(50², 128, 256)"),
    ("k256", (25, 32, 256), "(50², 128, 1024)"),
    ("d8", (13, 64, 128), "(25², 256, 512)"),
    ("d2", (50, 32, 128), "(100², 128, 512)"),
]
FRAMES = (1, 3, 5)          # the future frames at 1, 2, 3 s (2 Hz keyframes)
L2_KEYS = ("2", "4", "6")   # the same instants in the planning table


def load(path):
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        return None


rows, table = [], []
head = ("| setting | paper's setting | recon. Occ3D mIoU | mIoU 1s | 2s | 3s | Avg. (OccWorld conv.) "
        "| Avg. (Occ3D conv.) | L2 1s | 2s | 3s | Avg. L2 | ceiling (OccWorld) |")
table += [head, "|---" * (head.count("|") - 1) + "|"]
for name, (side, channels, K), paper in SETTINGS:
    label = f"({side}², {channels}, {K})" + (" base" if name == "base" else "")
    vae = load(os.path.join(R, f"vae_{name}_{SPLIT}.json"))
    ev = load(os.path.join(R, f"eval_{name}_{SPLIT}.json"))
    if vae is None or ev is None:
        table.append(f"| {label} | {paper} | not run | | | | | | | | | | |")
        continue
    recon = 100 * vae[0]["miou_occ3d"]
    f = ev["forecast"]["3d-occ"]
    ow = [100 * f["occworld"]["miou"][i] for i in FRAMES]
    o3 = [100 * f["occ3d"]["miou"][i] for i in FRAMES]
    l2 = [ev["planning"]["3d-occ"]["l2"]["single"][k] for k in L2_KEYS]
    ceiling = 100 * float(np.mean([ev["forecast"]["oracle"]["occworld"]["miou"][i] for i in FRAMES]))
    cells = " | ".join(f"{v:.2f}" for v in ow)
    l2c = " | ".join(f"{v:.2f}" for v in l2)
    table.append(f"| {label} | {paper} | {recon:.2f} | {cells} | {np.mean(ow):.2f} | {np.mean(o3):.2f} "
                 f"| {l2c} | {np.mean(l2):.2f} | {ceiling:.2f} |")
    rows.append({"setting": name, "label": label, "latent": side, "channels": channels,
                 "codebook": K, "paper_setting": paper, "split": SPLIT,
                 "recon_miou_occ3d": recon, "forecast_miou_occworld": ow,
                 "forecast_avg_occworld": float(np.mean(ow)), "forecast_miou_occ3d": o3,
                 "forecast_avg_occ3d": float(np.mean(o3)), "l2": l2, "l2_avg": float(np.mean(l2)),
                 "ceiling_occworld": ceiling})
print("\n".join(table))
with open(os.path.join(R, f"table4_{SPLIT}.json"), "w") as f:
    json.dump(rows, f, indent=1)
