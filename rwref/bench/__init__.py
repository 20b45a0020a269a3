"""``rwref bench``: timings with a baseline measured in the same run (the NumPy twin, one
thread, another commit or the float32 matmul rate), peak memory and the machine line.

    common.py    the machine line (CPU, vector extensions, BLAS, matmul rate), timers
    splat.py, attention.py, nn.py, vae.py, world.py, img2occ.py   one per stage or kernel
    against.py   the same step of another commit, in alternating subprocesses
"""
