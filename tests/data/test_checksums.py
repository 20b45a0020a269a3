"""Regenerating the smoke set (seed 0) gives the published one: strictly on the machine
kind that wrote tiny_data/checksums, portably on any other; and a one-ulp perturbation of
every result of rwref.data.pmath (the generator's transcendentals and small matrix
products) fails the strict check and passes the
portable one (what another CPU's NumPy does to the last bits)."""

import importlib.util
import os
import subprocess
import sys

import numpy as np
import pytest

from rwref.cli import main
from rwref.data.checksums import compare_checksums, dataset_checksums, parse_checksums
from rwref.data.portable import digest_path_for, machine_signature, read_digest, verify_dataset

CHECKSUMS = os.path.join(os.path.dirname(__file__), "..", "..", "tiny_data", "checksums",
                         "smoke_seed0.sha256")
HAVE_WORLD = importlib.util.find_spec("rwref.data.synth.generate") is not None


def _published():
    with open(CHECKSUMS) as f:
        return parse_checksums(f.read(), CHECKSUMS), read_digest(digest_path_for(CHECKSUMS))


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    out = tmp_path_factory.mktemp("regen") / "smoke"
    assert main(["data", "synth", "--preset", "smoke", "--out", str(out), "--seed", "0"]) == 0
    return out


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_WORLD, reason="the synthetic world is not available")
@pytest.mark.skipif(not os.path.isfile(CHECKSUMS), reason="no committed smoke_seed0.sha256")
def test_smoke_seed0_regenerates_the_published_set(regenerated):
    sums, digest = _published()
    report = verify_dataset(regenerated, sums, digest)
    assert report.ok, "regenerated smoke set differs from tiny_data/checksums:\n" + \
        "\n".join(report.lines() + report.strict_diffs[:20])
    if digest.meta["machine"] == machine_signature():
        # the machine kind and builds that wrote the checksums: every byte must agree
        assert report.strict_ok, "\n".join(report.strict_diffs[:20])


def _perturb_by_one_ulp(monkeypatch, seed):
    """Wrap every function of rwref.data.pmath (the generator's transcendentals and small
    matrix products) so that each result moves by -1, 0 or +1 ulp, drawn from a seeded
    generator."""
    from rwref.data import pmath
    rng = np.random.default_rng(seed)

    def wrap(fn):
        def perturbed(*args):
            y = np.asarray(fn(*args), dtype=np.float64)
            step = rng.integers(-1, 2, size=y.shape)
            out = np.where(step > 0, np.nextafter(y, np.inf), np.where(step < 0, np.nextafter(y, -np.inf), y))
            return out[()] if out.ndim == 0 else out
        return perturbed

    for name in pmath.__all__:
        if name != "wrap_angle":          # built from the others, so perturbed through them
            monkeypatch.setattr(pmath, name, wrap(getattr(pmath, name)))


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_WORLD, reason="the synthetic world is not available")
@pytest.mark.skipif(not os.path.isfile(CHECKSUMS), reason="no committed smoke_seed0.sha256")
def test_one_ulp_perturbation_fails_strict_and_passes_portable(regenerated, tmp_path, monkeypatch,
                                                               capsys):
    from rwref.pipeline.cli import _data_stage
    # `regenerated` first: the unperturbed run compiles the Numba kernels
    _perturb_by_one_ulp(monkeypatch, seed=1)
    out = tmp_path / "perturbed"
    capsys.readouterr()
    _data_stage("smoke", out, 0)          # the pipeline's data stage: synth, then the check
    monkeypatch.undo()
    said = capsys.readouterr().out
    assert "portable: verified" in said and "of 297 files differ in their bytes" in said
    sums, digest = _published()
    report = verify_dataset(out, sums, digest)
    # The perturbation reaches the bytes: images, LiDAR points and grids change ...
    assert not report.strict_ok
    assert {"image", "lidar", "occ3d"} <= set(report.differing), report.differing
    # ... but not the tables (rounded to 8 digits, one sign per quaternion), and the
    # contents stay within the portable tolerances.
    assert "table" not in report.differing, report.problems
    assert report.ok and report.portable_checked, "\n".join(report.lines())


def _other_cpu_paths_env() -> dict:
    """An environment in which NumPy and OpenBLAS take other code paths than by default,
    as they do on another CPU: NumPy's run-time SIMD dispatch off (X86_V3 = AVX2, X86_V4 =
    AVX-512, ...), OpenBLAS's kernels forced to Sandybridge (AVX, no FMA)."""
    try:
        from numpy._core._multiarray_umath import __cpu_dispatch__ as dispatch
    except ImportError:    # NumPy 1.x
        from numpy.core._multiarray_umath import __cpu_dispatch__ as dispatch
    env = dict(os.environ)
    env["NPY_DISABLE_CPU_FEATURES"] = " ".join(dispatch)
    env["OPENBLAS_CORETYPE"] = "Sandybridge"
    return env


def _cpu_has_avx() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return " avx " in f.read()
    except OSError:
        return False


@pytest.mark.slow
@pytest.mark.skipif(not HAVE_WORLD, reason="the synthetic world is not available")
@pytest.mark.skipif(not _cpu_has_avx(), reason="OpenBLAS's Sandybridge kernels need AVX")
def test_other_numpy_and_blas_code_paths_give_the_same_bytes(regenerated, tmp_path):
    """What we can do on one machine to stand in for another CPU: generate with NumPy's
    vectorised loops and OpenBLAS's kernels switched to other implementations. Every byte
    must agree (rwref/data/pmath.py keeps the generator off both)."""
    out = tmp_path / "other_paths"
    code = ("import sys; from rwref.cli import main; "
            f"sys.exit(main(['data', 'synth', '--preset', 'smoke', '--out', {str(out)!r}, '--seed', '0']))")
    proc = subprocess.run([sys.executable, "-c", code], env=_other_cpu_paths_env(),
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    diffs = compare_checksums(dataset_checksums(regenerated), dataset_checksums(out))
    assert not diffs, "\n".join(diffs[:20])


def test_committed_smoke_set_matches_its_checksums():
    """tiny_data/smoke (the embedded slice) is exactly the seed-0 smoke set."""
    root = os.path.join(os.path.dirname(CHECKSUMS), "..", "smoke")
    if not os.path.isdir(root):
        pytest.skip("tiny_data/smoke not present")
    with open(CHECKSUMS) as f:
        expected = parse_checksums(f.read(), CHECKSUMS)
    diffs = compare_checksums(expected, dataset_checksums(root))
    assert not diffs, "\n".join(diffs[:20])
