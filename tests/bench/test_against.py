"""rwref.bench.against: an earlier commit timed beside this checkout."""

import pytest

from rwref.bench.against import compare_against, export_revision, time_in_tree

# A step both trees can run that reports which rwref it imported, so the test can see
# that each subprocess used its own tree.
SNIPPET = """
import json, os, rwref
print(json.dumps({"step_s": 1.0 if os.getcwd() in rwref.__file__ else 99.0}))
"""


def test_each_tree_imports_its_own_rwref(tmp_path):
    tree = export_revision("HEAD", tmp_path)
    assert (tree / "rwref" / "__init__.py").is_file()
    assert time_in_tree(tree, SNIPPET)["step_s"] == 1.0


def test_each_side_reports_its_own_peak_rss(tmp_path):
    # a snippet that holds 200 MB at its peak: its process's peak RSS, not this one's
    tree = export_revision("HEAD", tmp_path)
    big = ("import numpy as np\nx = np.ones(25_000_000)\n"
           "print('{\"step_s\": 1.0}')\n")
    small = time_in_tree(tree, "print('{\"step_s\": 1.0}')")["peak_rss_mb"]
    held = time_in_tree(tree, big)["peak_rss_mb"]
    assert 1.0 < small < 150.0
    assert held - small > 180.0


def test_compare_against_head_reports_both_sides():
    r = compare_against("HEAD", SNIPPET, rounds=2)
    assert r["old_s"] == 1.0 and r["new_s"] == 1.0 and r["speedup"] == 1.0
    assert len(r["old_all"]) == 2 and len(r["new_all"]) == 2
    assert r["old_peak_rss_mb"] > 1.0 and r["new_peak_rss_mb"] > 1.0


def test_unknown_revision_is_named(tmp_path):
    with pytest.raises(SystemExit, match="no-such-rev"):
        export_revision("no-such-rev", tmp_path)


def test_a_failing_step_says_so(tmp_path):
    tree = export_revision("HEAD", tmp_path)
    with pytest.raises(SystemExit, match="the step failed"):
        time_in_tree(tree, "raise RuntimeError('boom')")


def _imports_outside_fallbacks(tree):
    """The ImportFrom nodes of a snippet, leaving out those in an ``except ImportError`` body
    (the fallback an older tree takes)."""
    import ast
    fallback = {id(n) for handler in ast.walk(tree) if isinstance(handler, ast.ExceptHandler)
                and getattr(handler.type, "id", None) == "ImportError"
                for n in ast.walk(handler)}
    return [n for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and id(n) not in fallback]


@pytest.mark.parametrize("module", ["rwref.bench.splat", "rwref.bench.world", "rwref.bench.vae"])
def test_each_against_snippet_imports_names_that_exist(module):
    # an earlier tree runs the same snippet: every name it imports must exist here too
    import ast
    import importlib
    snippet = importlib.import_module(module).STEP_SNIPPET.replace("REPEATS", "1")
    nodes = _imports_outside_fallbacks(ast.parse(snippet))
    assert nodes
    for node in nodes:
        target = importlib.import_module(node.module)
        for alias in node.names:
            assert hasattr(target, alias.name), (node.module, alias.name)


# The commit issue 22's ratios are taken against ("before the fast path"); its world stage
# still had the older module names, so the world snippet must import there too.
ISSUE_22_BASE = "393f970"


def test_world_snippet_imports_in_the_issue_22_base(tmp_path):
    import ast
    import subprocess

    from rwref.bench.against import REPO
    from rwref.bench.world import STEP_SNIPPET
    known = subprocess.run(["git", "-C", str(REPO), "cat-file", "-e", ISSUE_22_BASE + "^{commit}"],
                           capture_output=True)
    if known.returncode != 0:
        pytest.skip(f"this checkout's git history does not hold {ISSUE_22_BASE}")
    tree = export_revision(ISSUE_22_BASE, tmp_path)
    body = ast.parse(STEP_SNIPPET).body
    imports = [ast.unparse(n) for n in body if isinstance(n, (ast.Import, ast.ImportFrom, ast.Try))]
    assert any("loss_and_grads" in line for line in imports)
    probe = "\n".join(imports + ['print(json.dumps({"step_s": 1.0}))'])
    assert time_in_tree(tree, probe)["step_s"] == 1.0


def test_img2occ_step_source_runs_its_imports_in_the_issue_22_base(tmp_path):
    # --against pastes tiny_step's source into both trees: its imports and the pinned
    # TrainOptions fields must exist in the older tree too
    import ast
    import inspect
    import subprocess

    from rwref.bench.against import REPO
    from rwref.bench.img2occ import against_snippet, tiny_step
    known = subprocess.run(["git", "-C", str(REPO), "cat-file", "-e", ISSUE_22_BASE + "^{commit}"],
                           capture_output=True)
    if known.returncode != 0:
        pytest.skip(f"this checkout's git history does not hold {ISSUE_22_BASE}")
    source = inspect.getsource(tiny_step)
    assert source in against_snippet(1)
    func = ast.parse(source).body[0]
    imports = [ast.unparse(n) for n in func.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert any("objective_from_options" in line for line in imports)
    probe = "\n".join(["import json"] + imports + [
        "TrainOptions(depth_net_weight=1.0, termination_weight=3.0, sem2d_weight=1.0)",
        "random_batch, Img2Occ, AdamW, get_preset",
        'print(json.dumps({"step_s": 1.0}))'])
    tree = export_revision(ISSUE_22_BASE, tmp_path)
    assert time_in_tree(tree, probe)["step_s"] == 1.0


def test_print_comparison_prints_both_sides_and_the_ratio(capsys):
    from rwref.bench.against import print_comparison
    r = {"old_s": 1.5, "new_s": 0.5, "speedup": 3.0, "old_peak_rss_mb": 120.0,
         "new_peak_rss_mb": 80.0}
    print_comparison("tiny step", "abc123", r, time_key="iter_s")
    old, new, ratio = capsys.readouterr().out.splitlines()
    assert old.startswith("tiny step [abc123]") and "iter_s=1.5" in old and "peak_rss_mb=120" in old
    assert "[this checkout]" in new and "iter_s=0.5" in new and "peak_rss_mb=80" in new
    assert ratio.startswith("tiny step ratio vs abc123") and "old_over_new=3" in ratio
