"""Time one benchmark step of this checkout against an earlier commit, in the same run.

``rwref bench world --against REV`` (and ``vae``) exports REV with ``git archive`` into
a temporary folder, then times the same step in fresh subprocesses, alternating the
two trees (old, new, old, new, ...) so that a slow moment of the machine hits both.
Each subprocess imports ``rwref`` from its own tree only, warms up (Numba compiles
there), times ``repeats`` steps and prints the best; the ratio is old best / new best.

The step is named by a snippet both trees can run: it must print one JSON line
{"step_s": ...}. The snippets live with their benchmarks (``world.py``, ``vae.py``).
``time_in_tree`` appends one more line to every snippet, which prints the process's
peak RSS (VmHWM of /proc/self/status: the high-water mark of this program's own memory
since its exec; getrusage's ru_maxrss would also count the forked parent's pages), so
each side's peak memory is its own whatever the snippet; ``compare_against`` reports
the largest over the rounds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

__all__ = ["export_revision", "time_in_tree", "compare_against", "print_comparison"]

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


# Appended to every snippet: the peak resident memory of the process that ran it, in MB
# (the "VmHWM:   123456 kB" line).
_PEAK_RSS_LINE = ('\nimport json as _json\n'
                  '_hwm = [ln for ln in open("/proc/self/status") if ln.startswith("VmHWM:")]\n'
                  'print(_json.dumps({"peak_rss_mb": float(_hwm[0].split()[1]) / 1024.0}))\n')


def time_in_tree(tree: Path, snippet: str, timeout_s: float = 900) -> dict:
    """Run ``snippet`` with rwref imported from ``tree``; return {"step_s": its step_s,
    "peak_rss_mb": the process's peak RSS}."""
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")
    proc = subprocess.run([sys.executable, "-c", snippet + _PEAK_RSS_LINE], cwd=str(tree),
                          env=env, capture_output=True, text=True, timeout=timeout_s)
    found = {}
    for line in proc.stdout.splitlines():
        if line.startswith("{"):
            found.update(json.loads(line))
    if proc.returncode != 0 or "step_s" not in found or "peak_rss_mb" not in found:
        raise SystemExit(f"bench --against: the step failed in {tree}:\n{proc.stderr[-2000:]}")
    return {"step_s": float(found["step_s"]), "peak_rss_mb": float(found["peak_rss_mb"])}


def compare_against(rev: str, snippet: str, rounds: int = 3) -> dict:
    """Best step time and largest peak RSS of REV and of this checkout, alternating
    ``rounds`` times each."""
    with tempfile.TemporaryDirectory(prefix="rwref-against-") as tmp:
        old_tree = export_revision(rev, Path(tmp))
        old, new = [], []
        for _ in range(rounds):
            old.append(time_in_tree(old_tree, snippet))
            new.append(time_in_tree(REPO, snippet))
    old_s, new_s = (min(r["step_s"] for r in runs) for runs in (old, new))
    return {"old_s": old_s, "new_s": new_s, "speedup": old_s / new_s,
            "old_peak_rss_mb": max(r["peak_rss_mb"] for r in old),
            "new_peak_rss_mb": max(r["peak_rss_mb"] for r in new),
            "old_all": [r["step_s"] for r in old], "new_all": [r["step_s"] for r in new]}


def print_comparison(label: str, rev: str, r: dict, time_key: str = "step_s") -> None:
    """The three rows every ``--against`` bench prints from ``compare_against``'s result:
    REV's best time and peak RSS, this checkout's, and the ratio old / new."""
    from .common import format_row
    print(format_row(f"{label} [{rev}]", **{time_key: r["old_s"]},
                     peak_rss_mb=r["old_peak_rss_mb"]))
    print(format_row(f"{label} [this checkout]", **{time_key: r["new_s"]},
                     peak_rss_mb=r["new_peak_rss_mb"]))
    print(format_row(f"{label} ratio vs {rev}", old_over_new=r["speedup"]))
