"""Which pipeline stage needs which, and running independent stages side by side.

The stages after ``data`` form a small dependency graph. Img2Occ is trained on
2D labels and the tokenizer on ground-truth occupancy, so the camera branch
(img2occ -> labels -> occ) and the tokenizer branch (vae -> tokens -> world)
do not wait for each other until ``camtok`` needs Img2Occ's labels *and* the
tokenizer:

    img2occ -> labels -> occ ------------------------------.
                  \\                                          \\
                   camtok (labels + vae) -------------------> tables
                  /                                          /
    vae -> tokens -> world ---------------------------------'
       \\-> vae_eval ----------------------------------------'

Most of a training step is single-threaded NumPy: a second thread speeds the
AM-VAE step by 1.06x only (docs/performance.md). Two stages with one thread
each therefore use the two cores far better than one stage with two threads.

Thread counts are fixed by the plan, not by what happens to be running, so the
same command always runs every stage with the same number of threads: with
``jobs`` > 1 every stage that can overlap another gets ``cores // jobs``
threads, and ``tables``, which waits for every other stage, gets all cores.

:class:`StageScheduler` only decides; starting a stage and noticing that it has
finished are callbacks, so the tests drive it with a fake clock.
"""

from __future__ import annotations

import os
from typing import Callable

__all__ = ["DEPENDS", "PRIORITY", "ALONE", "descendants", "ancestors", "threads_for",
           "available_cores", "StageScheduler"]

# stage -> the stages it reads the outputs of ("data" always comes first)
DEPENDS = {
    "img2occ": (),
    "labels": ("img2occ",),
    "occ": ("labels",),
    "vae": (),
    "vae_eval": ("vae",),
    "tokens": ("vae",),
    "camtok": ("labels", "vae"),
    "world": ("tokens",),
    "tables": ("occ", "vae_eval", "camtok", "world"),
}

# Among ready stages, start the one on the longest remaining chain first: the
# tokenizer branch (vae -> tokens -> world) is the critical path.
PRIORITY = ["vae", "tokens", "world", "img2occ", "labels", "camtok", "vae_eval", "occ", "tables"]

# Stages that never overlap another one (their dependencies are everything else).
ALONE = {"tables"}


def descendants(stage: str) -> set:
    """``stage`` and every stage that (transitively) depends on it."""
    out, frontier = {stage}, [stage]
    while frontier:
        current = frontier.pop()
        for name, deps in DEPENDS.items():
            if current in deps and name not in out:
                out.add(name)
                frontier.append(name)
    return out


def ancestors(stage: str) -> set:
    """``stage`` and every stage it (transitively) depends on."""
    out, frontier = {stage}, [stage]
    while frontier:
        for dep in DEPENDS[frontier.pop()]:
            if dep not in out:
                out.add(dep)
                frontier.append(dep)
    return out


def available_cores() -> int:
    """Cores this process may run on (the affinity mask, not the machine's total)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:                      # not on Linux
        return max(1, os.cpu_count() or 1)


def threads_for(stage: str, jobs: int, cores: int) -> int:
    """Threads a stage runs with: all cores when it runs alone, else an equal share."""
    if jobs <= 1 or stage in ALONE:
        return cores
    return max(1, cores // jobs)


class StageScheduler:
    """Run ``todo`` (a set of stage names) respecting DEPENDS, at most ``jobs`` at once.

    ``done`` holds stages already finished (earlier invocations). ``start(stage)``
    launches a stage; ``wait()`` blocks until some started stage ends and returns
    ``(stage, ok)``. Returns the list of stages in the order they finished; stops
    launching after the first failure and raises once the running ones are back.
    """

    def __init__(self, todo: set, done: set, jobs: int):
        unknown = set(todo) - set(DEPENDS)
        if unknown:
            raise ValueError(f"unknown pipeline stages {sorted(unknown)}")
        missing = {dep for s in todo for dep in DEPENDS[s]} - set(todo) - set(done)
        if missing:
            raise ValueError(f"stages {sorted(missing)} must run first: neither finished nor "
                             f"part of this run")
        if jobs < 1:
            raise ValueError(f"--jobs must be >= 1, got {jobs}")
        self.todo, self.done, self.jobs = set(todo), set(done), jobs

    def ready(self, running: set) -> list:
        """Stages whose dependencies are all finished, in PRIORITY order."""
        return [s for s in PRIORITY if s in self.todo and s not in running
                and all(d in self.done for d in DEPENDS[s])]

    def run(self, start: Callable[[str], None], wait: Callable[[], tuple]) -> list:
        running, finished, failed = set(), [], None
        while self.todo or running:
            if failed is None:
                for stage in self.ready(running):
                    if len(running) >= self.jobs:
                        break
                    if stage in ALONE and running:
                        break                       # it waits until it has the machine alone
                    start(stage)
                    running.add(stage)
                    if stage in ALONE:
                        break
            if not running:
                break
            stage, ok = wait()
            running.discard(stage)
            self.todo.discard(stage)
            if ok:
                self.done.add(stage)
                finished.append(stage)
            elif failed is None:
                failed = stage
        if failed is not None:
            raise RuntimeError(failed)
        return finished
