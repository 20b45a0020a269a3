"""rwref.core.runtime.tune_allocator: freed memory is reused instead of faulted in again."""

import os
import subprocess
import sys
import textwrap

import pytest

from rwref.core.runtime import ALLOCATOR_SETTINGS, tune_allocator

# Allocate, touch and free a 20 MB array 20 times and count the page faults
# (minor faults: the kernel handing out fresh zeroed pages).
_PROBE = textwrap.dedent("""
    import resource, sys
    import numpy as np
    if sys.argv[1] == "tuned":
        from rwref.core.runtime import tune_allocator
        assert all(tune_allocator().values())
    n = int(sys.argv[2])
    np.ones(n, np.float32)                  # warm-up: the heap or mapping exists once
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        a = np.ones(n, np.float32)
        del a
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
""")


def _faults(mode: str, floats: int) -> int:
    out = subprocess.run([sys.executable, "-c", _PROBE, mode, str(floats)], capture_output=True,
                         text=True, check=True, env={k: v for k, v in os.environ.items()
                                                         if not k.startswith("MALLOC_")})
    return int(out.stdout.strip())


def test_settings_are_the_documented_ones():
    assert ALLOCATOR_SETTINGS == {"M_MMAP_THRESHOLD": 32 << 20, "M_TRIM_THRESHOLD": 1 << 30,
                                  "M_TOP_PAD": 64 << 20, "M_MMAP_MAX": 0}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt only")
def test_glibc_accepts_every_setting():
    assert tune_allocator() == {name: True for name in ALLOCATOR_SETTINGS}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt only")
@pytest.mark.parametrize("floats", [5_000_000, 16_000_000])   # 20 MB; 64 MB, above 32 MiB
def test_tuned_process_reuses_freed_memory(floats):
    untuned, tuned = _faults("default", floats), _faults("tuned", floats)
    # Untuned, every 20 MB array is a fresh mapping (thousands of faults, or tens
    # with transparent huge pages); tuned, the freed block is handed back as is.
    assert untuned >= 20, untuned
    assert tuned * 4 <= untuned, (tuned, untuned)


# CPU time the process burns while the main thread sleeps right after a matmul
# that ran on two cores: OpenBLAS's idle worker spins through the sleep unless
# quiet_blas_threads() ran before NumPy was imported.
_SPIN_PROBE = textwrap.dedent("""
    import os, sys, time
    os.environ.pop("OPENBLAS_THREAD_TIMEOUT", None)
    if sys.argv[1] == "quiet":
        from rwref.core.runtime import quiet_blas_threads
        assert quiet_blas_threads()
    import numpy as np
    a = np.ones((600, 600))
    a @ a
    c0 = time.process_time()
    time.sleep(0.05)
    print(time.process_time() - c0)
""")


def _spin_seconds(mode: str) -> float:
    # two BLAS threads whatever the caller's environment sets: one thread never spins
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}
    out = subprocess.run([sys.executable, "-c", _SPIN_PROBE, mode], capture_output=True,
                         text=True, check=True, env=env)
    return float(out.stdout.strip())


def _numpy_uses_openblas() -> bool:
    import numpy as np
    return "openblas" in str(np.show_config(mode="dicts")).lower()


@pytest.mark.skipif(not _numpy_uses_openblas(), reason="NumPy is not linked to OpenBLAS")
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="OpenBLAS runs one thread on one core")
def test_quiet_blas_threads_stops_the_idle_spin():
    assert _spin_seconds("default") > 0.02          # a worker spun through the 50 ms sleep
    assert _spin_seconds("quiet") < 0.01


def test_quiet_blas_threads_keeps_a_user_value(monkeypatch):
    from rwref.core.runtime import quiet_blas_threads
    monkeypatch.setenv("OPENBLAS_THREAD_TIMEOUT", "20")
    assert quiet_blas_threads() is False            # NumPy is already imported here
    assert os.environ["OPENBLAS_THREAD_TIMEOUT"] == "20"
