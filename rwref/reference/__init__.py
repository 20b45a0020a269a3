"""Reference outputs for other implementations (DESIGN.md §8): inputs, outputs and gradients
of every component as .npz files with a manifest.

    cases_*.py   one file per component: each case builds its inputs and runs the op
    registry.py  the list of cases;  io.py  reading and writing the case files
    compare.py   an implementation's arrays against ours, with per-case tolerances
    cli.py       rwref reference export / check
"""
