"""Shared pytest configuration.

* ``RWREF_PRESET`` (default ``smoke``) selects the size preset tests use.
* Tests marked ``slow`` are skipped when ``NUMBA_DISABLE_JIT=1``: the suite must
  pass in that mode, but JIT-free kernels are too slow for the heavy cases.
"""

import os
import sys

import numpy as np
import pytest

# The shared test helpers (tests/_sigint.py, tests/_damage.py) import as top-level modules
# from any test folder, also when only that folder is collected.
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

JIT_DISABLED = os.environ.get("NUMBA_DISABLE_JIT", "0") == "1"


def pytest_report_header(config):
    """The machine first: the CPU kind decides the last bits of NumPy's math and BLAS."""
    from rwref.data.portable import machine_signature
    sig = machine_signature()
    return [f"machine: {sig['cpu']}; NumPy SIMD: {' '.join(sig['simd']) or 'none'}; "
            f"numpy {sig['numpy']}, numba {sig['numba']}, opencv {sig['opencv']}"]


def pytest_collection_modifyitems(config, items):
    if not JIT_DISABLED:
        return
    skip = pytest.mark.skip(reason="slow test skipped with NUMBA_DISABLE_JIT=1")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def preset_name():
    return os.environ.get("RWREF_PRESET", "smoke")


@pytest.fixture
def sigint_default():
    """Python's own Ctrl-C handler for one test, whatever the suite was started with: a run in
    the background of a shell without job control (``nohup .ci/run &``) starts with SIGINT
    ignored, and the training loop keeps an ignored SIGINT ignored."""
    import signal
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


@pytest.fixture
def ctrl_c_on_call(monkeypatch):
    """ctrl_c_on_call(module, name, n): the n-th call of module.name raises KeyboardInterrupt
    (as a Ctrl-C in the middle of writing would); returns a dict whose "n" counts the calls."""
    def install(module, name, n):
        real, calls = getattr(module, name), {"n": 0}

        def wrapper(*args, **kw):
            calls["n"] += 1
            if calls["n"] == n:
                raise KeyboardInterrupt
            return real(*args, **kw)

        monkeypatch.setattr(module, name, wrapper)
        return calls
    return install



@pytest.fixture
def smoke_copy(tmp_path):
    """A private copy of tiny_data/smoke (links kept as links), for tests that damage it."""
    import shutil
    from pathlib import Path
    src = Path(__file__).resolve().parents[1] / "tiny_data" / "smoke"
    if not src.is_dir():
        pytest.skip("tiny_data/smoke not present")
    dst = tmp_path / "smoke"
    shutil.copytree(src, dst, symlinks=True)
    return dst
