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
same command is run again. ``--from STAGE`` re-runs a stage and every stage
that depends on it; ``--until STAGE`` runs a stage and only what it needs.

With ``--jobs 2`` (the default on a machine with two or more cores) the camera
branch (img2occ, labels, occ) and the tokenizer branch (vae, tokens, world) run
side by side, one thread each, as separate ``rwref`` processes whose output
goes to ``RUN/logs/<stage>.log`` (``tail -f`` one to follow its progress bar);
``rwref/pipeline/schedule.py`` explains the graph and the thread plan.
``--jobs 1`` runs the stages one after another in this process, with every
core each.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..cli_args import nonneg_int, positive_int
from ..pipeline.schedule import (DEPENDS, StageScheduler, ancestors, available_cores,
                                     descendants, threads_for)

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
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--from", dest="from_stage", choices=STAGES, default=None,
                   help="re-run this stage and every later one")
    p.add_argument("--until", choices=STAGES, default=None, help="stop after this stage")
    p.add_argument("--jobs", type=positive_int, default=None,
                   help="stages run side by side (default: 2 with >= 2 cores, else 1)")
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
    from ..cli import main
    print("$ rwref " + " ".join(argv), flush=True)
    rc = main(argv)
    if rc:
        raise SystemExit(f"pipeline: `rwref {' '.join(argv)}` failed with exit code {rc}")


def _data_stage(preset: str, data: Path, seed: int) -> None:
    """Synthesise the data set if the folder has none and check it against the
    published checksums: byte for byte, or, where bytes differ (another CPU's last
    bits), portably through the digest beside them (``rwref.data.portable``). Only a
    real difference stops the pipeline. Refuse a non-empty folder that is not a data set."""
    d, s = str(data), str(seed)
    if data.is_dir() and any(data.iterdir()) and not any(data.glob("v1.0-*")):
        raise SystemExit(f"pipeline: {data} exists but is not a data set (no v1.0-* "
                         f"table folder); point --data at one made by `rwref data "
                         f"synth`, or at a folder that does not exist yet")
    if not any(data.glob("v1.0-*")):          # also when the folder does not exist yet
        _run(["data", "synth", "--preset", preset, "--out", d, "--seed", s])
        sums = _CHECKSUMS / f"{preset}_seed{seed}.sha256"
        if sums.exists():   # the regenerated set must be the published one
            _run(["data", "checksum", d, "--check", str(sums)])
    else:
        print(f"[pipeline] data: using the existing data set {data}")


def _tail(path: Path, lines: int) -> str:
    text = path.read_text(errors="replace").splitlines() if path.exists() else []
    return "\n".join("    " + line for line in text[-lines:])


def _run_side_by_side(todo: set, done: set, jobs: int, cores: int, commands: dict, logs: Path,
                      before, finished, progress: bool) -> None:
    """Run ``todo`` as separate ``rwref`` processes, ``jobs`` at a time (see
    rwref/pipeline/schedule.py); each writes its output to ``logs/<stage>.log``."""
    from tqdm import tqdm
    logs.mkdir(parents=True, exist_ok=True)
    procs = {}                                   # stage -> (Popen, log file, t0, threads)
    bar = tqdm(total=len(todo), desc="pipeline", unit="stage", disable=not progress)

    def say(text):
        # above the bar when it is drawn, else a plain line
        if progress:
            bar.write(text)
        else:
            print(text, flush=True)

    def start(name):
        before(name)
        threads = threads_for(name, jobs, cores)
        env = dict(os.environ)
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                    "NUMBA_NUM_THREADS"):
            env[var] = str(threads)
        env["PYTHONUNBUFFERED"] = "1"
        # A stage's progress bar goes to its log (`tail -f` it); one update every
        # 15 s keeps the file small.
        env.setdefault("TQDM_MININTERVAL", "15")
        # appended, not truncated: a re-run after an interruption keeps the earlier attempt
        log = open(logs / f"{name}.log", "a")
        argv = commands[name]
        log.write(f"=== {time.strftime('%Y-%m-%d %H:%M:%S')} rwref {' '.join(argv)}\n")
        log.flush()
        say(f"$ rwref {' '.join(argv)}   [{threads} thread(s), log {logs / (name + '.log')}]")
        proc = subprocess.Popen([sys.executable, "-m", "rwref.cli"] + argv, stdout=log,
                                stderr=subprocess.STDOUT, env=env)
        procs[name] = (proc, log, time.perf_counter(), threads)
        bar.set_postfix_str("running: " + ", ".join(sorted(procs)))

    def wait():
        while True:
            for name, (proc, log, t0, threads) in list(procs.items()):
                if proc.poll() is not None:
                    log.close()
                    del procs[name]
                    seconds = round(time.perf_counter() - t0, 1)
                    ok = proc.returncode == 0
                    if ok:
                        finished(name, seconds, threads)
                        say(f"[pipeline] {name}: finished in {seconds} s\n"
                            f"{_tail(logs / (name + '.log'), 2)}")
                    else:
                        print(f"[pipeline] {name}: FAILED (exit code {proc.returncode}); the end "
                              f"of {logs / (name + '.log')}:\n{_tail(logs / (name + '.log'), 20)}",
                              file=sys.stderr, flush=True)
                    bar.update(1)
                    bar.set_postfix_str("running: " + (", ".join(sorted(procs)) or "-"))
                    return name, ok
            time.sleep(0.5)

    try:
        StageScheduler(todo, done, jobs).run(start, wait)
    except RuntimeError as failed:
        raise SystemExit(f"pipeline: stage {failed} failed; see {logs / (str(failed) + '.log')} "
                         f"(re-run the same command to resume)") from None
    except KeyboardInterrupt:
        # A terminal's Ctrl-C reaches the children too; a signal sent to this
        # process alone does not, so pass it on and let them save and stop.
        for proc, log, _, _ in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc, log, _, _ in procs.values():
            try:
                proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
            log.close()
        raise
    finally:
        bar.close()


def run_pipeline(preset: str, data: Path, run: Path, seed: int = 0, from_stage: str | None = None,
                 until: str | None = None, progress: bool = True, jobs: int | None = None) -> dict:
    cores = available_cores()
    jobs = (2 if cores >= 2 else 1) if jobs is None else int(jobs)
    if jobs < 1:
        raise SystemExit(f"pipeline: --jobs must be >= 1, got {jobs}")
    run.mkdir(parents=True, exist_ok=True)
    marks = run / "stages"
    marks.mkdir(exist_ok=True)
    if from_stage:
        again = {"data"} | set(DEPENDS) if from_stage == "data" else descendants(from_stage)
        for name in again:
            (marks / f"{name}.done").unlink(missing_ok=True)
    wanted = set(STAGES) if until is None else \
        ({"data"} if until == "data" else {"data"} | ancestors(until))
    quiet = [] if progress else ["--no-progress"]
    tables = run / "tables"
    tables.mkdir(exist_ok=True)
    timings = {}
    wall0 = time.perf_counter()
    if not (marks / "data.done").exists():
        t0 = time.perf_counter()
        _data_stage(preset, data, seed)
        timings["data"] = round(time.perf_counter() - t0, 1)
        (marks / "data.done").write_text(json.dumps({"seconds": timings["data"]}) + "\n")
    else:
        print(f"[pipeline] data: done earlier, skipped ({marks / 'data.done'})")
    d, s = str(data), str(seed)
    # Tables on the held-out test split when the data set has one (nothing is tuned there)
    from ..data.occ3d import read_annotations
    from ..data.splits import report_split
    split = report_split(read_annotations(data / "annotations.json"))
    commands = {
        "data": None,
        "img2occ": ["train", "img2occ", "--data", d, "--preset", preset, "--out",
                    str(run / "img2occ"), "--seed", s] + quiet,
        "labels": ["labels", "generate", "--checkpoint", str(run / "img2occ" / "checkpoint.npz"),
                   "--data", d, "--out", str(run / "labels")] + quiet,
        "occ": ["eval", "occ", "--pred", str(run / "labels"), "--data", d, "--split", split,
                "--method", "RenderWorld (rwref, Img2Occ)", "--out-md",
                str(tables / "table1_occupancy.md")],
        "vae": ["train", "vae", "--data", d, "--preset", preset, "--variant", "amvae", "--out",
                str(run / "vae"), "--seed", s] + quiet,
        "vae_eval": ["eval", "vae", "--checkpoint", str(run / "vae" / "checkpoint.npz"), "--data", d,
                     "--split", split, "--out", str(tables / "vae_reconstruction.json")],
        "tokens": ["tokens", "export", "--checkpoint", str(run / "vae" / "checkpoint.npz"),
                   "--data", d, "--out", str(run / "tokens"), "--overwrite"],
        "camtok": ["tokens", "export", "--checkpoint", str(run / "vae" / "checkpoint.npz"),
                   "--data", str(run / "camera_data"), "--out", str(run / "tokens_camera"),
                   "--overwrite"],
        "world": ["train", "world", "--tokens", str(run / "tokens"), "--data", d, "--preset", preset,
                  "--out", str(run / "world"), "--seed", s] + quiet,
        "tables": ["eval", "world", "--checkpoint", str(run / "world"), "--tokens",
                   str(run / "tokens"), "--tokens-camera", str(run / "tokens_camera"), "--data", d,
                   "--split", split, "--out-md", str(tables / "tables2_3_forecast_plan.md")] + quiet,
    }
    done = {name for name in DEPENDS if (marks / f"{name}.done").exists()}
    for name in sorted(done & wanted, key=STAGES.index):
        print(f"[pipeline] {name}: done earlier, skipped ({marks / f'{name}.done'})")
    todo = (wanted - {"data"}) - done

    def before(name):
        if name == "camtok":
            camera_view(data, run / "labels", run / "camera_data")

    def finished(name, seconds, threads):
        timings[name] = seconds
        (marks / f"{name}.done").write_text(json.dumps({"seconds": seconds,
                                                         "threads": threads}) + "\n")

    if jobs == 1:
        for name in [n for n in STAGES if n in todo]:
            t0 = time.perf_counter()
            before(name)
            _run(commands[name])
            finished(name, round(time.perf_counter() - t0, 1), cores)
    else:
        _run_side_by_side(todo, done, jobs, cores, commands, run / "logs", before, finished,
                          progress)
    wall = round(time.perf_counter() - wall0, 1)
    # every finished stage's time, including those of earlier (resumed) invocations
    recorded = {name: json.loads((marks / f"{name}.done").read_text())["seconds"]
                for name in STAGES if (marks / f"{name}.done").exists()}
    summary = {"preset": preset, "data": str(data), "run": str(run), "seed": seed,
               "jobs": jobs, "table_split": split,
               # the sum of the stage times; with jobs > 1 stages overlap, and the
               # time this invocation took is wall_seconds
               "stage_seconds": recorded, "total_seconds": round(sum(recorded.values()), 1),
               "this_invocation_seconds": timings, "wall_seconds": wall,
               "tables": sorted(str(p) for p in tables.iterdir())}
    from ..core.atomic import atomic_write_json
    atomic_write_json(run / "pipeline_summary.json", summary)
    print(f"[pipeline] finished; tables in {tables} ({split} split)")
    for path in sorted(tables.glob("*.md")):
        print(f"\n## {path.name}\n{path.read_text()}")
    return summary


_TINY_DATA = Path(__file__).resolve().parents[2] / "tiny_data"
_CHECKSUMS = _TINY_DATA / "checksums"


def _main(args) -> int:
    root = Path.cwd()
    default = _TINY_DATA / "smoke" if args.preset == "smoke" else \
        _TINY_DATA / "generated" / args.preset
    data = args.data or default
    run = args.run or root / "runs" / args.preset
    try:
        run_pipeline(args.preset, Path(data), Path(run), args.seed, args.from_stage, args.until,
                     progress=not args.no_progress, jobs=args.jobs)
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 1
    return 0
