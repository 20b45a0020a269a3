"""The shared training loop: exact resume and never overwriting a good checkpoint."""

import numpy as np
import pytest

from rwref.nn.optim import AdamW
from rwref.nn.training import TrainLoop


def _setup(tmp_path, rng_seed=0):
    params = {"w": np.zeros(3)}
    target = np.array([1.0, -2.0, 0.5])

    def step_fn(step, rng):
        x = rng.standard_normal((8, 3))              # the data stream uses the rng
        err = x @ (params["w"] - target)
        loss = float(np.mean(err ** 2))
        return loss, {"w": 2 * x.T @ err / len(err)}, {}

    loop = TrainLoop(params, AdamW(params, lr=0.05), lambda s: 0.05,
                     str(tmp_path / "ck.npz"), total_steps=20, checkpoint_every=5,
                     meta={"model": "toy"}, progress=False)
    return loop, step_fn, np.random.default_rng(rng_seed)


def test_resume_gives_identical_losses(tmp_path):
    a, fa, ra = _setup(tmp_path / "a")
    (tmp_path / "a").mkdir()
    full = a.run(fa, ra)
    (tmp_path / "b").mkdir()
    b, fb, rb = _setup(tmp_path / "b")
    b.run(fb, rb, stop_after=7)           # "interrupted" after 7 steps (checkpoint at 7)
    c, fc, rc = _setup(tmp_path / "b", rng_seed=999)   # a fresh process, other seed
    resumed = c.run(fc, rc)
    assert c.step == 20
    assert resumed == full                # bitwise-identical loss trajectory
    assert np.mean(full[-5:]) < np.mean(full[:5])   # it is actually training


def test_non_finite_parameters_keep_the_last_good_checkpoint(tmp_path):
    loop, step_fn, rng = _setup(tmp_path)
    loop.run(step_fn, rng, stop_after=5)
    before = (tmp_path / "ck.npz").read_bytes()
    loop.params["w"][0] = np.nan
    with pytest.raises(FloatingPointError, match="not finite"):
        loop.save(rng)
    assert (tmp_path / "ck.npz").read_bytes() == before


def test_checkpoint_from_another_model_is_rejected(tmp_path):
    loop, step_fn, rng = _setup(tmp_path)
    loop.run(step_fn, rng, stop_after=5)
    other, f2, r2 = _setup(tmp_path)
    other.meta = {"model": "other"}
    with pytest.raises(ValueError, match="model='toy'"):
        other.run(f2, r2)


def test_another_variant_is_named_before_any_shape_mismatch(tmp_path):
    """A checkpoint of another variant has other parameter shapes too; the error must
    name the variant (what the user got wrong), not the first mismatching array."""
    params = {"w": np.zeros(3)}
    loop = TrainLoop(params, AdamW(params, lr=0.05), lambda s: 0.05, str(tmp_path / "ck.npz"),
                     total_steps=4, checkpoint_every=2, meta={"model": "toy", "variant": "a"},
                     progress=False)
    loop.run(lambda step, rng: (1.0, {"w": np.ones(3)}, {}), np.random.default_rng(0))
    other = {"w": np.zeros(5)}                        # the other variant's shapes
    loop_b = TrainLoop(other, AdamW(other, lr=0.05), lambda s: 0.05, str(tmp_path / "ck.npz"),
                       total_steps=4, checkpoint_every=2, meta={"model": "toy", "variant": "b"},
                       progress=False)
    with pytest.raises(ValueError, match="variant='a', this run has variant='b'"):
        loop_b.try_resume(np.random.default_rng(0))


def _full_run(tmp_path):
    (tmp_path / "full").mkdir()
    loop, step_fn, rng = _setup(tmp_path / "full")
    history = loop.run(step_fn, rng)
    return history, loop.params["w"].copy()


def _resume_after(tmp_path, loop):
    """A fresh process (other seed) resuming from the interrupted run's checkpoint."""
    c, fc, rc = _setup(tmp_path / "cut", rng_seed=999)
    history = c.run(fc, rc)
    assert c.step == 20
    return history, c.params["w"]


def test_ctrl_c_inside_a_step_replays_that_step(tmp_path):
    """Ctrl-C after step 12's batch was drawn: the step is dropped and the generator's
    state from before it saved, so the resumed run draws the same batch again."""
    full, w_full = _full_run(tmp_path)
    (tmp_path / "cut").mkdir()
    loop, step_fn, rng = _setup(tmp_path / "cut")

    def interrupted(step, rng_):
        out = step_fn(step, rng_)            # the rng has drawn this step's batch
        if step == 12:
            raise KeyboardInterrupt
        return out

    with pytest.raises(KeyboardInterrupt):
        loop.run(interrupted, rng)
    assert loop.step == 12
    resumed, w = _resume_after(tmp_path, loop)
    assert resumed == full                   # bitwise
    assert np.array_equal(w, w_full)


class _SignalsInItsFinalizer:
    """An object whose __del__ sends SIGINT and keeps running: the handler runs inside
    the finalizer, where a KeyboardInterrupt would be printed and dropped by Python."""

    def __del__(self):
        import os
        import signal
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(1000):                  # bytecodes for the handler to run between
            pass


def _signal_in_step(step_fn, at_step: int, times: int, in_finalizer: bool = False):
    import os
    import signal

    def step(step_, rng_):
        out = step_fn(step_, rng_)             # the rng has drawn this step's batch
        if step_ == at_step:
            for _ in range(times):
                if in_finalizer:
                    _SignalsInItsFinalizer()   # dropped at once: __del__ runs here
                else:
                    os.kill(os.getpid(), signal.SIGINT)
        return out
    return step


@pytest.mark.usefixtures("sigint_default")
def test_first_real_ctrl_c_finishes_the_step_then_stops(tmp_path):
    """One SIGINT inside step 12's maths: step 12 is completed and applied, the run stops
    with a checkpoint after it (step 13), and the resumed run is exact."""
    full, w_full = _full_run(tmp_path)
    (tmp_path / "cut").mkdir()
    loop, step_fn, rng = _setup(tmp_path / "cut")
    with pytest.raises(KeyboardInterrupt):
        loop.run(_signal_in_step(step_fn, 12, times=1), rng)
    assert loop.step == 13 and len(loop.history) == 13
    resumed, w = _resume_after(tmp_path, loop)
    assert resumed == full
    assert np.array_equal(w, w_full)


@pytest.mark.usefixtures("sigint_default")
def test_second_real_ctrl_c_stops_inside_the_step(tmp_path):
    """Two SIGINTs inside step 12's maths: the step is dropped at once (step 12 saved,
    with the generator from before its batch), and the resumed run is exact."""
    full, w_full = _full_run(tmp_path)
    (tmp_path / "cut").mkdir()
    loop, step_fn, rng = _setup(tmp_path / "cut")
    with pytest.raises(KeyboardInterrupt):
        loop.run(_signal_in_step(step_fn, 12, times=2), rng)
    assert loop.step == 12
    resumed, w = _resume_after(tmp_path, loop)
    assert resumed == full
    assert np.array_equal(w, w_full)


@pytest.mark.usefixtures("sigint_default")
def test_ctrl_c_during_a_finalizer_is_not_lost(tmp_path, capfd):
    """A SIGINT whose handler runs inside a __del__ in the step: raising there would be
    'Exception ignored' and training would go on to the end; it must stop after the step."""
    (tmp_path / "cut").mkdir()
    loop, step_fn, rng = _setup(tmp_path / "cut")
    with pytest.raises(KeyboardInterrupt):
        loop.run(_signal_in_step(step_fn, 12, times=1, in_finalizer=True), rng)
    assert loop.step == 13
    assert "Exception ignored" not in capfd.readouterr().err


@pytest.mark.usefixtures("sigint_default")
def test_ctrl_c_after_the_last_step_still_stops(tmp_path):
    """A SIGINT during the last step's checkpoint write (after its release): the run is
    complete and saved, and the interrupt still reaches the caller."""
    import os
    import signal
    (tmp_path / "cut").mkdir()
    loop, step_fn, rng = _setup(tmp_path / "cut")
    real_save = loop.save

    def save_with_signal(rng_):
        if loop.step == 20:
            os.kill(os.getpid(), signal.SIGINT)
        real_save(rng_)

    loop.save = save_with_signal
    with pytest.raises(KeyboardInterrupt):
        loop.run(step_fn, rng)
    assert loop.step == 20
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def _loop_with_signal_in_update(tmp_path, at_step: int):
    """The loop of tmp_path/cut whose optimiser sends this process a SIGINT in the middle of
    step ``at_step``'s update (between two parameter updates)."""
    import os
    import signal
    (tmp_path / "cut").mkdir()
    loop, step_fn, rng = _setup(tmp_path / "cut")
    real_step = loop.optimizer.step

    def step_with_signal(grads, lr):
        if loop.step == at_step:
            os.kill(os.getpid(), signal.SIGINT)
        real_step(grads, lr=lr)

    loop.optimizer.step = step_with_signal
    return loop, step_fn, rng


@pytest.mark.usefixtures("sigint_default")
def test_ctrl_c_while_a_step_is_applied_waits_for_it(tmp_path):
    """A real SIGINT in the middle of the optimiser's update: the update finishes, the
    checkpoint is at the step boundary after it, and the resumed run is exact."""
    import signal

    full, w_full = _full_run(tmp_path)
    loop, step_fn, rng = _loop_with_signal_in_update(tmp_path, at_step=9)
    with pytest.raises(KeyboardInterrupt):
        loop.run(step_fn, rng)
    assert loop.step == 10 and len(loop.history) == 10
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # handler restored
    resumed, w = _resume_after(tmp_path, loop)
    assert resumed == full
    assert np.array_equal(w, w_full)


@pytest.mark.parametrize("key,value", [("seed", 1), ("batch", 4), ("lr", 0.1)])
def test_resume_with_other_settings_is_refused(tmp_path, key, value):
    loop, step_fn, rng = _setup(tmp_path)
    loop.meta.update(seed=0, batch=2, lr=0.05)
    loop.run(step_fn, rng, stop_after=5)
    before = (tmp_path / "ck.npz").read_bytes()
    other, f2, r2 = _setup(tmp_path)
    other.meta.update(seed=0, batch=2, lr=0.05)
    other.meta[key] = value
    with pytest.raises(ValueError, match=f"trained with {key}=.* \\(this run: {value!r}\\)"):
        other.run(f2, r2)
    assert (tmp_path / "ck.npz").read_bytes() == before      # the checkpoint is untouched
    # an "options" dict (img2occ's meta) is read the same way; None means "not given"
    opts, f3, r3 = _setup(tmp_path)
    opts.meta.update(options={"seed": 0, "batch": 2, "lr": None})
    opts.run(f3, r3, stop_after=1)
    assert opts.step == 6


def test_a_checkpoint_beyond_the_requested_steps_is_refused(tmp_path):
    loop, step_fn, rng = _setup(tmp_path)
    loop.run(step_fn, rng)                           # 20 steps
    short, f2, r2 = _setup(tmp_path)
    short.total_steps = 12
    with pytest.raises(ValueError, match="at step 20, beyond this run's 12 steps"):
        short.run(f2, r2)
    done, f3, r3 = _setup(tmp_path)                  # the same length: finished, nothing to do
    assert done.run(f3, r3) == loop.history and done.step == 20


def test_an_ignored_ctrl_c_stays_ignored(tmp_path):
    """A process started with SIGINT ignored (nohup, a background job without job control)
    keeps it so: the loop installs no handler, a SIGINT changes nothing, the run finishes."""
    import signal
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        full, w_full = _full_run(tmp_path)
        loop, step_fn, rng = _loop_with_signal_in_update(tmp_path, at_step=9)
        loop.run(step_fn, rng)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, old)
    assert loop.step == 20 and loop.history == full
    assert np.array_equal(loop.params["w"], w_full)
