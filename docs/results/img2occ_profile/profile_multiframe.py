"""cProfile of the tiny Img2Occ training step as the default trains it: a real training
sample of the tiny set, its previous keyframe, the neighbour keyframes t-2 .. t+2 (30 cameras
rendered: 6 current + 4 x 6 neighbours), the default objective, forward and backward, with
the model at initialisation. `rwref bench img2occ --profile` times the six-camera step on a
random batch; this is the step the pipeline runs. Run from the repository root, alone:

    .venv/bin/python docs/results/img2occ_profile/profile_multiframe.py [DATA]
"""

import sys

from rwref.core.runtime import quiet_blas_threads, tune_allocator

quiet_blas_threads()
tune_allocator()

import numpy as np  # noqa: E402  (after the process settings, as every rwref command)

from rwref.bench.common import machine_header, print_profile, profile_step  # noqa: E402
from rwref.config import get_preset  # noqa: E402
from rwref.data.dataset import TinyDataset  # noqa: E402
from rwref.img2occ.model import Img2Occ, ModelSpec  # noqa: E402
from rwref.img2occ.train import (TrainOptions, objective_from_options,  # noqa: E402
                                 prepare_step_inputs)


def main(data: str = "tiny_data/generated/tiny") -> None:
    preset = get_preset("tiny")
    train = TinyDataset(data, preset, "train")
    spec = ModelSpec.from_preset(preset)
    model = Img2Occ(np.random.default_rng(0), spec, np.float32)
    objective = objective_from_options(model, TrainOptions(), None)   # no class weights
    rng = np.random.default_rng(0)
    k = preset.img2occ.multi_frame

    def step():
        i = int(rng.integers(len(train)))
        _, _, _, cache = objective.run(*prepare_step_inputs(train, i, spec, k, model.dtype))
        objective.backward(1.0, cache)
    print(machine_header())
    print_profile(f"img2occ tiny step, K = {k}, real sample", *profile_step(step, steps=3, top=25))


if __name__ == "__main__":
    main(*sys.argv[1:])
