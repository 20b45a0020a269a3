"""Helpers of the exact-resume tests: interrupt a command with real SIGINTs, then compare
its final checkpoint with an uninterrupted run's. (Imported by path, like _handmade.)"""

import os

import numpy as np


def default_sigint() -> None:
    """``preexec_fn`` of the SIGINT tests' subprocesses: Ctrl-C back to its default action.
    A test run started in the background of a shell without job control (``nohup .ci/run &``)
    inherits SIGINT ignored, and Python keeps an ignored SIGINT ignored (so does rwref's
    training loop), so the signals these tests send would do nothing."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def uninterrupted_run(command, tmp_path) -> None:
    """The uninterrupted run ``command(tmp_path / "full")`` that an interrupted one is
    compared with, after the same command into ``tmp_path / "warm"``. The first run puts every
    Numba kernel it uses into the on-disk cache: Numba compiles a parallel kernel differently
    when it compiles it fresh than when it loads it from the cache (numba issue 10617; here
    GroupNorm's backward dx differs by an ulp), and the interrupted attempts load from the
    cache, so without it a cold cache would make the test compare compile states, not resumes."""
    import subprocess
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    for name in ("warm", "full"):
        subprocess.run(command(tmp_path / name), env=env, check=True, capture_output=True,
                       timeout=600)


def sigint_resume_run(command: list, out_dir, delays=(1.0, 2.6, 1.9, 3.2), env=None) -> int:
    """Run ``command`` (a subprocess argv), send it SIGINT ``delays[k]`` seconds into attempt
    k (counted from when ``out_dir`` exists, i.e. after start-up), and run it again until it
    finishes by itself. Returns how many attempts the SIGINT stopped; every attempt must end
    with 0, 130 (Ctrl-C caught by ``rwref.cli.main``) or death by SIGINT, never a traceback.
    Death by SIGINT is CPython's own exit for a Ctrl-C it counts as unhandled: a signal that
    lands in the first milliseconds of start-up (on a re-run ``out_dir`` exists already, so
    the delay starts with the process) can end that way even after ``main`` printed its
    message (measured: 3 of 24 re-runs with the signal 0.6-0.8 s after the start, strace shows
    CPython's reset-to-default and self-kill). Used by the exact-resume tests of each stage."""
    import signal
    import subprocess
    import time
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", NUMBA_NUM_THREADS="1", **(env or {}))
    interrupts = 0
    for delay in list(delays) + [None]:
        proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                preexec_fn=default_sigint)
        sent = False
        if delay is not None:
            started = time.monotonic()
            while not os.path.isdir(out_dir) and proc.poll() is None and time.monotonic() - started < 120:
                time.sleep(0.05)
            time.sleep(delay)
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                sent = True
        _, err = proc.communicate(timeout=900)
        text = err.decode()
        assert proc.returncode in (0, 130, -signal.SIGINT) and "Traceback" not in text, (
            f"exit status {proc.returncode} after a SIGINT {delay} s in:\n" + text[-3000:])
        if proc.returncode == 0:
            return interrupts
        interrupts += sent                    # stopped by the SIGINT, not finished
    raise AssertionError("the last, uninterrupted attempt did not finish")


def checkpoint_arrays(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _meta(arr) -> dict:
    import json
    return json.loads(bytes(arr).decode() if arr.dtype == np.uint8 else str(arr.reshape(-1)[0]))


def assert_same_checkpoint(got_path, want_path, paths_may_differ=()) -> None:
    """Every array bitwise equal; in the JSON ``meta``, the keys ``paths_may_differ`` (where
    a run folder's own path is recorded) are left out of the comparison."""
    got, want = checkpoint_arrays(got_path), checkpoint_arrays(want_path)
    assert set(got) == set(want)
    differ = [k for k in want if not np.array_equal(got[k], want[k])]
    if "meta" in differ and paths_may_differ:
        g, w = _meta(got["meta"]), _meta(want["meta"])
        if {k: v for k, v in g.items() if k not in paths_may_differ} == \
                {k: v for k, v in w.items() if k not in paths_may_differ}:
            differ.remove("meta")
    assert not differ, f"{len(differ)} of {len(want)} arrays differ, e.g. {differ[:5]}"
