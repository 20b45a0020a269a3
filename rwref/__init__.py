"""rwref: a NumPy/Numba reference implementation of RenderWorld.

Every differentiable op is a ``forward``/``backward`` pair with an explicit cache
(see ``docs/conventions.md``). Equation numbers ("Eq. N") follow ``docs/equations.md``.

Reading order, the paper's pipeline from images to plans (each package's ``__init__``
lists its files in the order to read them):

    data/       the synthetic town and the nuScenes / lidarseg / Occ3D readers and writers;
                2D labels from LiDAR; the train / val / test split
    splat/      Gaussian splatting, Eq. 1-5 (the reference; kernels in splat/fast/)
    img2occ/    §III-A, Eq. 1-7: images -> Gaussians -> 2D losses; the 3D labels it writes
    amvae/      §III-B, Eq. 8-16: the AM-VAE scene tokenizer and the OccWorld VQ-VAE
    world/      §III-C, Eq. 17-20: multi-scale tokens, masked temporal attention, ego token
    eval/       Tables 1-3: occupancy mIoU, forecasting mIoU / IoU, planning L2 and
                collisions, Copy&Paste and constant-velocity baselines
    pipeline/   ``rwref pipeline``: every stage above, end to end

Underneath: ``nn/`` (the differentiable building blocks and their fast twins in
``nn/fast/``), ``core/`` (input checks, atomic files, checkpoints, process settings, backend
choice, specs, checkpoint loading). Around it:
``reference/`` (reference outputs for other implementations), ``viz/`` (meshcat),
``export/``, ``occ_render/`` and ``bench/``.
"""

__version__ = "0.1.0"
