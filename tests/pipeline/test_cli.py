"""`rwref pipeline --preset smoke`: the whole chain end to end (what CI runs), its
resume, and the model-free rows against the committed results.

The smoke models are trained for 20 steps, so their numbers mean nothing; the
baselines (Copy&Paste, constant velocity) do not depend on training and must equal
``docs/results/smoke/tables2_3_forecast_plan.json`` exactly.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from rwref.cli import main
from rwref.pipeline.cli import STAGES

ROOT = Path(__file__).resolve().parents[2]
SMOKE_DATA = ROOT / "tiny_data" / "smoke"
COMMITTED = ROOT / "docs" / "results" / "smoke"


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("pipeline") / "run"
    rc = main(["pipeline", "--preset", "smoke", "--data", str(SMOKE_DATA), "--run", str(run),
               "--no-progress", "--jobs", "2"])
    assert rc == 0
    return run


@pytest.mark.slow
def test_every_stage_finishes_and_writes_its_tables(smoke_run):
    for name in STAGES:
        assert (smoke_run / "stages" / f"{name}.done").exists(), name
    tables = smoke_run / "tables"
    for name in ("table1_occupancy.md", "table1_occupancy.json", "vae_reconstruction.json",
                 "tables2_3_forecast_plan.md", "tables2_3_forecast_plan.json"):
        assert (tables / name).is_file(), name
    summary = json.loads((smoke_run / "pipeline_summary.json").read_text())
    assert set(summary["stage_seconds"]) == set(STAGES)
    assert summary["total_seconds"] == pytest.approx(sum(summary["stage_seconds"].values()),
                                                     abs=0.5)
    # two cores: the camera and tokenizer branches ran side by side, each stage as
    # its own process with its own log, so the wall time is below the stage sum
    assert summary["jobs"] == 2
    assert 0 < summary["wall_seconds"] < summary["total_seconds"]
    for name in set(STAGES) - {"data"}:
        assert (smoke_run / "logs" / f"{name}.log").is_file(), name
    threads = {name: json.loads((smoke_run / "stages" / f"{name}.done").read_text())["threads"]
               for name in set(STAGES) - {"data"}}
    assert threads["vae"] == 1 and threads["img2occ"] == 1 and threads["tables"] == 2
    md = (tables / "tables2_3_forecast_plan.md").read_text()
    for row in ("| Copy&Paste | 3D-Occ |", "| rwref world model | Camera |",
                "| Constant velocity | - |"):
        assert row in md, row


@pytest.mark.slow
def test_model_free_rows_equal_the_committed_results(smoke_run):
    ours = json.loads((smoke_run / "tables" / "tables2_3_forecast_plan.json").read_text())
    ref = json.loads((COMMITTED / "tables2_3_forecast_plan.json").read_text())
    assert ours["windows"] == ref["windows"] and ours["windows"] > 0
    for conv in ("occworld", "occ3d"):
        for metric in ("miou", "iou"):
            np.testing.assert_allclose(ours["forecast"]["copy"][conv][metric],
                                       ref["forecast"]["copy"][conv][metric], rtol=0, atol=1e-12)
    for baseline in ("cv", "cvyaw"):
        for conv in ("single", "stp3"):
            for k, v in ref["planning"][baseline]["l2"][conv].items():
                assert ours["planning"][baseline]["l2"][conv][k] == pytest.approx(v, abs=1e-9)


@pytest.mark.slow
def test_rerun_skips_finished_stages_and_from_reruns_the_rest(smoke_run, capsys):
    capsys.readouterr()
    args = ["pipeline", "--preset", "smoke", "--data", str(SMOKE_DATA), "--run", str(smoke_run),
            "--no-progress"]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert all(f"[pipeline] {name}: done earlier, skipped" in out for name in STAGES)
    before = (smoke_run / "tables" / "tables2_3_forecast_plan.json").read_text()
    assert main(args + ["--from", "tables"]) == 0
    out = capsys.readouterr().out
    assert "[pipeline] world: done earlier, skipped" in out
    assert "$ rwref eval world" in out
    # the evaluation is deterministic: the re-run rewrites the same numbers
    assert (smoke_run / "tables" / "tables2_3_forecast_plan.json").read_text() == before


def test_a_folder_that_is_not_a_data_set_is_refused(tmp_path, capsys):
    """A non-empty folder without the nuScenes tables is an error that says what to run,
    not a synthesis into somebody's folder."""
    bad = tmp_path / "not_data"
    bad.mkdir()
    (bad / "README").write_text("not a data set")
    rc = main(["pipeline", "--preset", "smoke", "--data", str(bad), "--run",
               str(tmp_path / "run"), "--until", "img2occ", "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "not_data" in err and "no v1.0-*" in err and "rwref data synth" in err
    assert not (tmp_path / "run" / "stages" / "data.done").exists()


@pytest.mark.slow
def test_jobs_1_runs_in_process_and_until_runs_only_what_a_stage_needs(tmp_path, capsys):
    run = tmp_path / "run"
    rc = main(["pipeline", "--preset", "smoke", "--data", str(SMOKE_DATA), "--run", str(run),
               "--until", "vae_eval", "--jobs", "1", "--no-progress"])
    assert rc == 0
    finished = {p.stem for p in (run / "stages").glob("*.done")}
    assert finished == {"data", "vae", "vae_eval"}     # not img2occ: vae_eval does not need it
    assert not (run / "logs").exists()                 # in-process: output went to stdout
    assert "$ rwref train vae" in capsys.readouterr().out
    summary = json.loads((run / "pipeline_summary.json").read_text())
    assert summary["jobs"] == 1
    assert json.loads((run / "stages" / "vae.done").read_text())["threads"] >= 1


def test_bad_jobs_is_refused(tmp_path, capsys):
    rc = main(["pipeline", "--preset", "smoke", "--data", str(SMOKE_DATA), "--run",
               str(tmp_path / "run"), "--jobs", "0", "--no-progress"])
    assert rc == 2                        # a usage error (rwref/cli_args.py)
    assert "argument --jobs: must be an integer >= 1" in capsys.readouterr().err


def test_a_failing_stage_side_by_side_names_its_log(tmp_path, capsys):
    """img2occ marked done without its checkpoint: labels fails in its own process;
    the pipeline says which stage failed, shows the end of its log and stops."""
    run = tmp_path / "run"
    (run / "stages").mkdir(parents=True)
    for name in ("data", "img2occ"):
        (run / "stages" / f"{name}.done").write_text('{"seconds": 0.0}\n')
    rc = main(["pipeline", "--preset", "smoke", "--data", str(SMOKE_DATA), "--run", str(run),
               "--until", "occ", "--jobs", "2", "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "stage labels failed" in err and str(run / "logs" / "labels.log") in err
    assert "checkpoint" in err                       # the tail of the log says what is missing
    assert not (run / "stages" / "labels.done").exists()
    assert not (run / "stages" / "occ.done").exists()  # never started after the failure


@pytest.mark.slow
def test_ctrl_c_side_by_side_stops_every_stage_and_the_same_command_resumes(tmp_path):
    """Ctrl-C in a terminal reaches the whole process group: the pipeline and its
    running stages stop (exit 130, no marker for the interrupted stages), and the same
    command then finishes the run."""
    import os
    import signal
    import subprocess
    import sys
    import time
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "rwref.cli", "pipeline", "--preset", "smoke", "--data",
           str(SMOKE_DATA), "--run", str(run), "--jobs", "2", "--no-progress"]
    sys.path.insert(0, str(ROOT / "tests"))
    from _sigint import default_sigint
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True,        # its own group, like a terminal job
                            preexec_fn=default_sigint)
    deadline = time.time() + 120
    while not (run / "logs" / "img2occ.log").exists() and time.time() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)                                       # both first stages are running
    os.killpg(proc.pid, signal.SIGINT)
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 130, out
    assert "interrupted" in out
    done = {p.stem for p in (run / "stages").glob("*.done")}
    assert "tables" not in done and "img2occ" not in done, done
    # the same command resumes and completes every stage
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout + again.stderr
    assert {p.stem for p in (run / "stages").glob("*.done")} == set(STAGES)


@pytest.mark.slow
def test_sigint_and_rerun_give_the_uninterrupted_tables(smoke_run, tmp_path):
    """Real SIGINTs into `rwref pipeline` (forwarded to its stage processes), then the same
    command again: every stage checkpoint and every table equals the uninterrupted run's
    (same machine; timings aside)."""
    import sys
    sys.path.insert(0, str(ROOT / "tests"))
    from _sigint import assert_same_checkpoint, sigint_resume_run
    run = tmp_path / "run"
    command = [sys.executable, "-m", "rwref.cli", "pipeline", "--preset", "smoke", "--data",
               str(SMOKE_DATA), "--run", str(run), "--no-progress", "--jobs", "2"]
    assert sigint_resume_run(command, run, delays=(3.0, 2.0, 4.0)) >= 1
    for stage in ("img2occ", "vae", "world"):
        names = sorted(p.name for p in (smoke_run / stage).glob("*.npz"))
        assert names, stage
        for name in names:
            assert_same_checkpoint(run / stage / name, smoke_run / stage / name,
                                   paths_may_differ=("tokens_dir",))   # the run folder's path
    for table in sorted((smoke_run / "tables").glob("*.json")):
        # the tables name their run's checkpoints: compare with the run folders' paths masked
        got = (run / "tables" / table.name).read_text().replace(str(run), "RUN")
        want = table.read_text().replace(str(smoke_run), "RUN")
        assert json.loads(got) == json.loads(want), table.name
