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
from rwref.pipeline_cli import STAGES

ROOT = Path(__file__).resolve().parents[1]
SMOKE_DATA = ROOT / "tiny_data" / "smoke"
COMMITTED = ROOT / "docs" / "results" / "smoke"


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("pipeline") / "run"
    rc = main(["pipeline", "--preset", "smoke", "--data", str(SMOKE_DATA), "--run", str(run),
               "--no-progress"])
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
