"""rwref.runtime.tune_allocator: freed memory is reused instead of faulted in again."""

import subprocess
import sys
import textwrap

import pytest

from rwref.runtime import ALLOCATOR_SETTINGS, tune_allocator

# Allocate, touch and free a 20 MB array 20 times and count the page faults
# (minor faults: the kernel handing out fresh zeroed pages).
_PROBE = textwrap.dedent("""
    import resource, sys
    import numpy as np
    if sys.argv[1] == "tuned":
        from rwref.runtime import tune_allocator
        assert all(tune_allocator().values())
    np.ones(5_000_000, np.float32)          # warm-up: the heap or mapping exists once
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(20):
        a = np.ones(5_000_000, np.float32)  # 20 MB, below the 32 MiB heap threshold
        del a
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
""")


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True,
                         check=True)
    return int(out.stdout.strip())


def test_settings_are_the_documented_ones():
    assert ALLOCATOR_SETTINGS == {"M_MMAP_THRESHOLD": 32 << 20, "M_TRIM_THRESHOLD": 1 << 30,
                                  "M_TOP_PAD": 64 << 20}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt only")
def test_glibc_accepts_every_setting():
    assert tune_allocator() == {name: True for name in ALLOCATOR_SETTINGS}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc mallopt only")
def test_tuned_process_reuses_freed_memory():
    untuned, tuned = _faults("default"), _faults("tuned")
    # Untuned, every 20 MB array is a fresh mapping (thousands of faults, or tens
    # with transparent huge pages); tuned, the freed block is handed back as is.
    assert untuned >= 20, untuned
    assert tuned * 4 <= untuned, (tuned, untuned)
