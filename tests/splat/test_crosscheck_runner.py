"""Run the optional gsplat cross-check in its own interpreter.

torch and gsplat are kept out of the main environment. When
``RWREF_XCHECK_PYTHON`` names a Python that has them (``.ci/run`` builds one), the
cross-check test file runs there and must pass; otherwise this skips.
"""

import os
import subprocess
from pathlib import Path

import pytest

pytestmark = pytest.mark.crosscheck


def test_gsplat_crosscheck_in_separate_venv():
    python = os.environ.get("RWREF_XCHECK_PYTHON")
    if not python or not Path(python).exists():
        pytest.skip("RWREF_XCHECK_PYTHON not set (no torch/gsplat interpreter)")
    probe = subprocess.run([python, "-c", "import torch, gsplat, rwref"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"{python} lacks torch/gsplat/rwref: {probe.stderr.decode()[-300:]}")
    here = Path(__file__).resolve().parent
    r = subprocess.run([python, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                        str(here / "test_crosscheck_gsplat.py")],
                       capture_output=True, text=True, cwd=here.parents[1], timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert " passed" in r.stdout and "skipped" not in r.stdout.split("\n")[-2], r.stdout[-500:]
