"""Table 2/3 per tokenizer (issue 20 item 4) from runs/tokenizer_study/eval_<tok>_s<seed>.json."""
import json, sys
import numpy as np
R = sys.argv[1] if len(sys.argv) > 1 else "runs/tokenizer_study"
SUFFIX = sys.argv[2] if len(sys.argv) > 2 else ""
seeds = [0, 1]
toks = {"amvae": "AM-VAE tokens", "vqvae": "VQ-VAE tokens"}
rows = []
def cells(vals):
    return " | ".join(f"{v:.2f}" for v in vals)
out = ["| world model on | seed | mIoU 1s | 2s | 3s | Avg. (OccWorld conv.) | mIoU 1s | 2s | 3s | Avg. (Occ3D conv.) | L2 1s | 2s | 3s | tokenizer ceiling mIoU (OccWorld) |",
       "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
summary = {}
for tok, name in toks.items():
    per = []
    for s in seeds:
        try:
            d = json.load(open(f"{R}/eval_{tok}_s{s}{SUFFIX}.json"))
        except FileNotFoundError:
            continue
        f = d["forecast"]["3d-occ"]
        ow = [100 * f["occworld"]["miou"][i] for i in (1, 3, 5)]   # frames at 1, 2, 3 s
        o3 = [100 * f["occ3d"]["miou"][i] for i in (1, 3, 5)]
        l2 = [d["planning"]["3d-occ"]["l2"]["single"][k] for k in ("2", "4", "6")]
        ceil = 100 * np.mean([d["forecast"]["oracle"]["occworld"]["miou"][i] for i in (1, 3, 5)])
        out.append(f"| {name} | {s} | {cells(ow)} | {np.mean(ow):.2f} | {cells(o3)} | {np.mean(o3):.2f} | {cells(l2)} | {ceil:.2f} |")
        per.append((np.mean(ow), np.mean(o3), np.mean(l2)))
    if per:
        a = np.array(per)
        summary[name] = a
for name, a in summary.items():
    m, sd = a.mean(0), (a.std(0, ddof=1) if len(a) > 1 else np.zeros(3))
    out.append(f"| {name}, mean ± sd over {len(a)} seeds | | | | | {m[0]:.2f} ± {sd[0]:.2f} | | | | {m[1]:.2f} ± {sd[1]:.2f} | | | avg {m[2]:.2f} ± {sd[2]:.2f} | |")
print("\n".join(out))
