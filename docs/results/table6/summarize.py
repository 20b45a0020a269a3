"""Table 6 from `rwref eval vae --out` files: one row per run and mean +- sd per variant."""
import json, statistics, sys
from collections import defaultdict

def rows(path):
    return json.load(open(path))

def key(r):
    return (r["variant"], r.get("encoder", "2d"), r.get("trunks", "shared"))

def fmt(xs):
    xs = [100 * x for x in xs]
    return f"{statistics.mean(xs):.2f} ± {statistics.stdev(xs):.2f}" if len(xs) > 1 else f"{xs[0]:.2f}"

for path in sys.argv[1:]:
    runs = rows(path)
    print(f"\n## {path} ({runs[0]['split']} split, {len(runs)} runs)\n")
    print("| variant | encoder | trunks | seed | parameters | Occ3D mIoU | OccWorld mIoU | IoU |")
    print("|---|---|---|---|---|---|---|---|")
    by = defaultdict(list)
    for r in sorted(runs, key=lambda r: (key(r), r["seed"])):
        by[key(r)].append(r)
        print(f"| {r['variant']} | {r.get('encoder')} | {r.get('trunks')} | {r['seed']} | {r['parameters']:,} | "
              f"{100*r['miou_occ3d']:.2f} | {100*r['miou_occworld']:.2f} | {100*r['iou_occworld']:.2f} |")
    print("\n| variant | encoder | trunks | seeds | Occ3D mIoU | OccWorld mIoU | IoU |")
    print("|---|---|---|---|---|---|---|")
    for k, rs in by.items():
        print(f"| {k[0]} | {k[1]} | {k[2]} | {','.join(str(r['seed']) for r in rs)} | "
              f"{fmt([r['miou_occ3d'] for r in rs])} | {fmt([r['miou_occworld'] for r in rs])} | "
              f"{fmt([r['iou_occworld'] for r in rs])} |")
    # paired differences against the VQ-VAE, seed by seed
    base = {r["seed"]: r for r in by.get(("vqvae", "2d", "shared"), [])}
    for k, rs in by.items():
        if k[0] == "vqvae":
            continue
        d = [100 * (r["miou_occ3d"] - base[r["seed"]]["miou_occ3d"]) for r in rs if r["seed"] in base]
        if len(d) > 1:
            se = statistics.stdev(d) / len(d) ** 0.5
            print(f"- {k}: paired Occ3D mIoU difference to the VQ-VAE over seeds "
                  f"{[r['seed'] for r in rs if r['seed'] in base]}: {statistics.mean(d):+.2f} ± {se:.2f} (standard error); "
                  f"per seed {', '.join(f'{x:+.2f}' for x in d)}")
        elif d:
            print(f"- {k}: seed {rs[0]['seed']} minus the VQ-VAE: {d[0]:+.2f}")
