"""``rwref bench splat``'s timing helpers: best of a window of calls, and the settling
calls made before each thread count (docs/performance.md, session 8)."""

import time

from rwref.bench.splat import _settle, _time


def _sleeper(durations):
    """fn() that sleeps for the next of ``durations`` each call (then the last one)."""
    calls = []

    def fn():
        d = durations[min(len(calls), len(durations) - 1)]
        calls.append(d)
        time.sleep(d)
    return fn, calls


def test_time_takes_the_best_of_at_least_repeats_calls():
    fn, calls = _sleeper([0.0, 0.03, 0.01, 0.02])
    wall, cpu = _time(fn, repeats=3, warmup=1)
    assert len(calls) == 4                      # 1 warm-up, 3 timed
    assert 0.009 <= wall < 0.02                 # the 0.01 s call, not the warm-up's 0.0
    assert cpu < wall                           # sleeping uses no CPU


def test_time_keeps_calling_for_min_s():
    fn, calls = _sleeper([0.01])
    t0 = time.perf_counter()
    _time(fn, repeats=2, warmup=0, min_s=0.1)
    assert time.perf_counter() - t0 >= 0.1
    assert len(calls) > 2                       # went on past repeats (each call also runs gc)


def test_settle_calls_at_least_once_and_for_the_given_time():
    fn, calls = _sleeper([0.02])
    assert _settle(fn, 0.0) == 1 and len(calls) == 1
    t0 = time.perf_counter()
    n = _settle(fn, 0.1)
    assert time.perf_counter() - t0 >= 0.1 and n >= 4
