"""``rwref bench img2occ`` measures in forked children; a failing child must not hang it.

Each test runs in a fresh interpreter: ``measure`` forks, and a pytest process that
has already run Numba's OpenMP kernels (any earlier test) cannot fork a child that
uses them. That case has its own test: a clear error instead of a dead child.
"""

import subprocess
import sys
import textwrap

import pytest


def _run(code: str) -> subprocess.CompletedProcess:
    prelude = "from rwref.bench.img2occ import measure\n"
    return subprocess.run([sys.executable, "-c", prelude + textwrap.dedent(code)],
                          capture_output=True, text=True, timeout=300)


def test_measure_returns_time_memory_and_the_value():
    r = _run("""
        seconds, traced_mb, rss_mb, value = measure(lambda: sum(range(1000)))
        assert value == 499500 and seconds >= 0 and traced_mb >= 0, (seconds, traced_mb, value)
        print("ok")
    """)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_a_failing_child_raises_its_error():
    r = _run("""
        def boom():
            raise ValueError("bad scene")
        try:
            measure(boom)
        except RuntimeError as exc:
            print(exc)
    """)
    assert r.returncode == 0 and "bad scene" in r.stdout, r.stderr


def test_a_dead_child_raises_with_its_exit_code():
    r = _run("""
        import os
        try:
            measure(lambda: os._exit(3))
        except RuntimeError as exc:
            print(exc)
    """)
    assert r.returncode == 0 and "exit code 3" in r.stdout, r.stderr


def test_a_parent_on_openmp_threads_gets_a_clear_error():
    r = _run("""
        import numba
        import numpy as np
        from rwref.splat.fast.pixel_box import cut_and_box_numba
        cut_and_box_numba(np.ones((4, 3), np.float32), np.full(4, 0.5, np.float32), np.float32)
        if numba.threading_layer() != "omp":
            print("skip: threading layer", numba.threading_layer())
        else:
            try:
                measure(lambda: 1)
            except RuntimeError as exc:
                print(exc)
    """)
    assert r.returncode == 0, r.stderr
    if r.stdout.startswith("skip"):
        pytest.skip(r.stdout.strip())      # TBB or workqueue: forking is not refused
    assert "fresh process" in r.stdout, r.stdout


def test_tiny_step_trains_every_parameter_and_stays_finite():
    # the step --profile and --against time is a real training step: AdamW moves the weights
    # (two steps: the view MLP's second layer starts at zero, so its first layer's bias gets
    # a gradient from the second step on)
    r = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import gc
        import numpy as np
        from rwref.bench import img2occ
        from rwref.img2occ.model import Img2Occ
        seen = []
        init = Img2Occ.__init__
        def spy(self, *a, **k):
            init(self, *a, **k)
            seen.append(self)
        Img2Occ.__init__ = spy
        step = img2occ.tiny_step()
        model = seen[0]
        before = {k: v.copy() for k, v in model.params.items()}
        step(); step()
        moved = sum(not np.array_equal(before[k], v) for k, v in model.params.items())
        assert all(np.isfinite(v).all() for v in model.params.values())
        print(moved, len(before))
    """)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    moved, total = map(int, r.stdout.split())
    assert total > 10 and moved == total
