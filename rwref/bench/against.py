"""Time one benchmark step of this checkout against an earlier commit, in the same run.

``rwref bench world --against REV`` (and ``vae``) exports REV with ``git archive`` into
a temporary folder, then times the same step in fresh subprocesses, alternating the
two trees (old, new, old, new, ...) so that a slow moment of the machine hits both.
Each subprocess imports ``rwref`` from its own tree only, warms up (Numba compiles
there), times ``repeats`` steps and prints the best; the ratio is old best / new best.

The step is named by a snippet both trees can run: it must print one JSON line
{"step_s": ...}. The snippets live with their benchmarks (``world.py``, ``vae.py``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

__all__ = ["export_revision", "time_in_tree", "compare_against"]

REPO = Path(__file__).resolve().parents[2]


def export_revision(rev: str, dest: Path) -> Path:
    """``git archive REV`` unpacked into dest; raises naming REV if git does not know it."""
    try:
        data = subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", rev],
                              check=True, capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError) as err:
        msg = getattr(err, "stderr", b"") or b""
        raise SystemExit(f"bench --against: cannot export revision {rev!r} from {REPO}: "
                         f"{msg.decode(errors='replace').strip() or err}") from None
    archive = dest / "tree.tar"
    archive.write_bytes(data)
    with tarfile.open(archive) as tar:
        tar.extractall(dest / "tree", filter="data")
    archive.unlink()
    return dest / "tree"


def time_in_tree(tree: Path, snippet: str, timeout_s: float = 900) -> float:
    """Run ``snippet`` with rwref imported from ``tree``; return its step_s."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run([sys.executable, "-c", snippet], cwd=str(tree), env=env,
                          capture_output=True, text=True, timeout=timeout_s)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"bench --against: the step failed in {tree}:\n{proc.stderr[-2000:]}")
    return float(json.loads(lines[-1])["step_s"])


def compare_against(rev: str, snippet: str, rounds: int = 3) -> dict:
    """Best step time of REV and of this checkout, alternating ``rounds`` times each."""
    with tempfile.TemporaryDirectory(prefix="rwref-against-") as tmp:
        old_tree = export_revision(rev, Path(tmp))
        old, new = [], []
        for _ in range(rounds):
            old.append(time_in_tree(old_tree, snippet))
            new.append(time_in_tree(REPO, snippet))
    return {"old_s": min(old), "new_s": min(new), "speedup": min(old) / min(new),
            "old_all": old, "new_all": new}
