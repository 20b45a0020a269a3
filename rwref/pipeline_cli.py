"""``rwref pipeline --preset smoke|tiny``: the whole paper, stage by stage.

    data     rwref data synth            (only if the data folder is missing)
    img2occ  rwref train img2occ         (Eq. 1-7, 2D labels only)
    labels   rwref labels generate       (Img2Occ -> Occ3D labels.npz)
    occ      rwref eval occ              (Table 1 layout)
    vae      rwref train vae --variant amvae   (Eq. 8-16, 19)
    vae_eval rwref eval vae              (reconstruction mIoU)
    tokens   rwref tokens export         (ground-truth occupancy -> tokens)
    camtok   rwref tokens export         (Img2Occ labels -> tokens, the camera-input rows)
    world    rwref train world           (Eq. 17-20)
    tables   rwref eval world            (Tables 2 and 3, with the baselines)

Every stage writes ``RUN/stages/<name>.done`` when it finishes and is skipped
when that marker exists; the training stages also resume from their own
checkpoints, so an interrupted pipeline continues where it stopped when the
same command is run again. ``--from STAGE`` re-runs from a stage on.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

__all__ = ["STAGES", "register", "run_pipeline", "camera_view"]

STAGES = ["data", "img2occ", "labels", "occ", "vae", "vae_eval", "tokens", "camtok", "world",
          "tables"]


def register(subparsers) -> None:
    p = subparsers.add_parser("pipeline", help="data -> Img2Occ -> labels -> AM-VAE -> world "
                                               "model -> all tables (resumable)")
    p.add_argument("--preset", default="tiny", choices=("smoke", "tiny", "paper"))
    p.add_argument("--data", type=Path, default=None,
                   help="data folder (default: tiny_data/smoke for smoke, else "
                        "tiny_data/generated/<preset>; made if missing)")
    p.add_argument("--run", type=Path, default=None, help="run folder (default: runs/<preset>)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--from", dest="from_stage", choices=STAGES, default=None,
                   help="re-run this stage and every later one")
    p.add_argument("--until", choices=STAGES, default=None, help="stop after this stage")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_main)


def camera_view(data: Path, labels: Path, out: Path) -> Path:
    """A data folder that is ``data`` except that ``gts/`` is Img2Occ's labels.

    Built from symbolic links, so the tokenizer reads predicted occupancy through
    exactly the code path it uses for ground truth.
    """
    data, labels, out = Path(data).resolve(), Path(labels).resolve(), Path(out)
    if not (labels / "gts").is_dir():
        raise FileNotFoundError(f"{labels}/gts missing: run `rwref labels generate` first")
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for entry in data.iterdir():
        target = labels / "gts" if entry.name == "gts" else entry
        os.symlink(target, tmp / entry.name)
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    return out


def _run(argv: list[str]) -> None:
    from rwref.cli import main
    print("$ rwref " + " ".join(argv), flush=True)
    rc = main(argv)
    if rc:
        raise SystemExit(f"pipeline: `rwref {' '.join(argv)}` failed with exit code {rc}")


def run_pipeline(preset: str, data: Path, run: Path, seed: int = 0, from_stage: str | None = None,
                 until: str | None = None, progress: bool = True) -> dict:
    run.mkdir(parents=True, exist_ok=True)
    marks = run / "stages"
    marks.mkdir(exist_ok=True)
    if from_stage:
        for name in STAGES[STAGES.index(from_stage):]:
            (marks / f"{name}.done").unlink(missing_ok=True)
    quiet = [] if progress else ["--no-progress"]
    tables = run / "tables"
    tables.mkdir(exist_ok=True)
    d, s = str(data), str(seed)
    commands = {
        "data": None,
        "img2occ": ["train", "img2occ", "--data", d, "--preset", preset, "--out",
                    str(run / "img2occ"), "--seed", s] + quiet,
        "labels": ["labels", "generate", "--checkpoint", str(run / "img2occ" / "checkpoint.npz"),
                   "--data", d, "--out", str(run / "labels")] + quiet,
        "occ": ["eval", "occ", "--pred", str(run / "labels"), "--data", d, "--split", "val",
                "--method", "RenderWorld (rwref, Img2Occ)", "--out-md",
                str(tables / "table1_occupancy.md")],
        "vae": ["train", "vae", "--data", d, "--preset", preset, "--variant", "amvae", "--out",
                str(run / "vae"), "--seed", s] + quiet,
        "vae_eval": ["eval", "vae", "--checkpoint", str(run / "vae" / "checkpoint.npz"), "--data", d,
                     "--split", "val", "--out", str(tables / "vae_reconstruction.json")],
        "tokens": ["tokens", "export", "--checkpoint", str(run / "vae" / "checkpoint.npz"),
                   "--data", d, "--out", str(run / "tokens"), "--overwrite"],
        "camtok": ["tokens", "export", "--checkpoint", str(run / "vae" / "checkpoint.npz"),
                   "--data", str(run / "camera_data"), "--out", str(run / "tokens_camera"),
                   "--overwrite"],
        "world": ["train", "world", "--tokens", str(run / "tokens"), "--data", d, "--preset", preset,
                  "--out", str(run / "world"), "--seed", s] + quiet,
        "tables": ["eval", "world", "--checkpoint", str(run / "world"), "--tokens",
                   str(run / "tokens"), "--tokens-camera", str(run / "tokens_camera"), "--data", d,
                   "--split", "val", "--out-md", str(tables / "tables2_3_forecast_plan.md")] + quiet,
    }
    timings = {}
    for name in STAGES:
        done = marks / f"{name}.done"
        if done.exists():
            print(f"[pipeline] {name}: done earlier, skipped ({done})")
        else:
            t0 = time.perf_counter()
            if name == "data":
                if data.is_dir() and any(data.iterdir()) and not any(data.glob("v1.0-*")):
                    raise SystemExit(f"pipeline: {data} exists but is not a data set (no v1.0-* "
                                     f"table folder); point --data at one made by `rwref data "
                                     f"synth`, or at a folder that does not exist yet")
                if not any(data.glob("v1.0-*")):
                    _run(["data", "synth", "--preset", preset, "--out", d, "--seed", s])
                    sums = _CHECKSUMS / f"{preset}_seed{seed}.sha256"
                    if sums.exists():   # the regenerated set must be the published one
                        _run(["data", "checksum", d, "--check", str(sums)])
                else:
                    print(f"[pipeline] data: using the existing data set {data}")
            else:
                if name == "camtok":
                    camera_view(data, run / "labels", run / "camera_data")
                _run(commands[name])
            timings[name] = round(time.perf_counter() - t0, 1)
            done.write_text(json.dumps({"seconds": timings[name]}) + "\n")
        if until and name == until:
            break
    # every finished stage's time, including those of earlier (resumed) invocations
    recorded = {name: json.loads((marks / f"{name}.done").read_text())["seconds"]
                for name in STAGES if (marks / f"{name}.done").exists()}
    summary = {"preset": preset, "data": str(data), "run": str(run), "seed": seed,
               "stage_seconds": recorded, "total_seconds": round(sum(recorded.values()), 1),
               "this_invocation_seconds": timings,
               "tables": sorted(str(p) for p in tables.iterdir())}
    from rwref.nn.atomic import atomic_write_json
    atomic_write_json(run / "pipeline_summary.json", summary)
    print(f"[pipeline] finished; tables in {tables}")
    for path in sorted(tables.glob("*.md")):
        print(f"\n## {path.name}\n{path.read_text()}")
    return summary


_TINY_DATA = Path(__file__).resolve().parents[1] / "tiny_data"
_CHECKSUMS = _TINY_DATA / "checksums"


def _main(args) -> int:
    root = Path.cwd()
    default = _TINY_DATA / "smoke" if args.preset == "smoke" else \
        _TINY_DATA / "generated" / args.preset
    data = args.data or default
    run = args.run or root / "runs" / args.preset
    try:
        run_pipeline(args.preset, Path(data), Path(run), args.seed, args.from_stage, args.until,
                     progress=not args.no_progress)
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 1
    return 0
