"""``rwref bench img2occ`` measures in forked children; a failing child must not hang it."""

import os

import pytest

from rwref.bench.img2occ import measure


def _boom():
    raise ValueError("bad scene")


def test_measure_returns_time_memory_and_the_value():
    seconds, traced_mb, rss_mb, value = measure(lambda: sum(range(1000)))
    assert value == 499500 and seconds >= 0 and traced_mb >= 0


def test_a_failing_child_raises_its_error():
    with pytest.raises(RuntimeError, match="bad scene"):
        measure(_boom)


def test_a_dead_child_raises_with_its_exit_code():
    with pytest.raises(RuntimeError, match="exit code 3"):
        measure(lambda: os._exit(3))
