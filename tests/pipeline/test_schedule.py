"""The pipeline's stage graph and scheduler, driven with a fake clock."""

import heapq

import pytest

from rwref.pipeline.cli import STAGES
from rwref.pipeline.schedule import (ALONE, DEPENDS, PRIORITY, StageScheduler, ancestors,
                                     descendants, threads_for)

# Rough stage lengths (minutes) of the tiny preset; only their order matters here.
LENGTH = {"img2occ": 8, "labels": 4, "occ": 0.1, "vae": 12, "vae_eval": 0.7, "tokens": 1,
          "camtok": 1, "world": 5, "tables": 5}


def simulate(todo, done=(), jobs=2, fail=None):
    """Run the scheduler with fake stages; returns (start log, finish order, makespan)."""
    clock, heap, log = [0.0], [], []

    def start(name):
        log.append((clock[0], name))
        heapq.heappush(heap, (clock[0] + LENGTH[name], name))

    def wait():
        t, name = heapq.heappop(heap)
        clock[0] = t
        return name, name != fail

    order = StageScheduler(set(todo), set(done), jobs).run(start, wait)
    return log, order, clock[0]


def test_graph_covers_every_stage_and_is_consistent():
    assert set(DEPENDS) | {"data"} == set(STAGES)
    assert set(PRIORITY) == set(DEPENDS)
    for name, deps in DEPENDS.items():            # STAGES lists every stage after its inputs
        assert all(STAGES.index(d) < STAGES.index(name) for d in deps), name
    assert descendants("labels") == {"labels", "occ", "camtok", "tables"}
    assert descendants("tables") == {"tables"}
    assert ancestors("camtok") == {"camtok", "labels", "img2occ", "vae"}
    assert ancestors("tables") == set(DEPENDS)


def test_every_stage_runs_after_its_inputs_and_two_at_a_time():
    log, order, makespan = simulate(set(DEPENDS))
    assert sorted(order) == sorted(DEPENDS)
    finished_at = {}
    for name in order:                            # recompute finish times from the log
        started = dict((n, s) for s, n in log)[name]
        finished_at[name] = started + LENGTH[name]
    for start, name in log:
        for dep in DEPENDS[name]:
            assert finished_at[dep] <= start, (name, dep)
        running = [n for s, n in log if s <= start < s + LENGTH[n]]
        assert len(running) <= 2, (start, running)
    assert log[0][1] == "vae" and log[1][1] == "img2occ"  # critical path first, both at t=0
    # Side by side is shorter than one after another (what --jobs 1 does).
    assert makespan < sum(LENGTH.values()) - 8
    _, _, serial = simulate(set(DEPENDS), jobs=1)
    assert serial == pytest.approx(sum(LENGTH.values()))


def test_tables_waits_until_it_has_the_machine_alone():
    log, _, _ = simulate(set(DEPENDS))
    start_tables = dict((n, s) for s, n in log)["tables"]
    for s, n in log:
        if n != "tables":
            assert s + LENGTH[n] <= start_tables, n
    assert ALONE == {"tables"}


def test_threads_are_fixed_by_the_plan():
    assert threads_for("vae", 2, 2) == 1 and threads_for("img2occ", 2, 2) == 1
    assert threads_for("tables", 2, 2) == 2            # runs alone
    assert threads_for("vae", 1, 2) == 2               # one after another: every core
    assert threads_for("vae", 2, 8) == 4 and threads_for("vae", 4, 2) == 1


def test_resume_runs_only_what_is_left():
    done = {"img2occ", "labels", "vae"}
    log, order, _ = simulate(set(DEPENDS) - done, done=done)
    assert {n for _, n in log} == set(DEPENDS) - done


def test_a_failure_stops_new_stages_and_is_reported():
    with pytest.raises(RuntimeError, match="img2occ"):
        simulate(set(DEPENDS), fail="img2occ")
    started = []
    # vae ends, then img2occ fails while tokens runs; tokens is waited for
    pending = iter([("vae", True), ("img2occ", False), ("tokens", True)])
    with pytest.raises(RuntimeError):
        StageScheduler(set(DEPENDS), set(), 2).run(started.append, lambda: next(pending))
    # after vae finished, tokens started; after img2occ failed, nothing new
    assert started == ["vae", "img2occ", "tokens"]


def test_missing_inputs_and_bad_arguments_are_named():
    with pytest.raises(ValueError, match="img2occ"):
        StageScheduler({"labels"}, set(), 2)
    with pytest.raises(ValueError, match="unknown"):
        StageScheduler({"nope"}, set(), 2)
    with pytest.raises(ValueError, match="jobs"):
        StageScheduler({"vae"}, set(), 0)
