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
    assert time_in_tree(tree, SNIPPET) == 1.0


def test_compare_against_head_reports_both_sides():
    r = compare_against("HEAD", SNIPPET, rounds=2)
    assert r["old_s"] == 1.0 and r["new_s"] == 1.0 and r["speedup"] == 1.0
    assert len(r["old_all"]) == 2 and len(r["new_all"]) == 2


def test_unknown_revision_is_named(tmp_path):
    with pytest.raises(SystemExit, match="no-such-rev"):
        export_revision("no-such-rev", tmp_path)


def test_a_failing_step_says_so(tmp_path):
    tree = export_revision("HEAD", tmp_path)
    with pytest.raises(SystemExit, match="the step failed"):
        time_in_tree(tree, "raise RuntimeError('boom')")


@pytest.mark.parametrize("module", ["rwref.bench.splat", "rwref.bench.world"])
def test_each_against_snippet_imports_names_that_exist(module):
    # an earlier tree runs the same snippet: every name it imports must exist here too
    import ast
    import importlib
    snippet = importlib.import_module(module).STEP_SNIPPET.replace("REPEATS", "1")
    for node in ast.walk(ast.parse(snippet)):
        if isinstance(node, ast.ImportFrom):
            target = importlib.import_module(node.module)
            for alias in node.names:
                assert hasattr(target, alias.name), (node.module, alias.name)
