"""Gaussian splatting (paper §III-A, Eq. 1-5): the readable NumPy reference.

Every file here is the reference a reader studies, each a forward/backward pair with
its maths in the docstring. Read them in the order the renderer runs them:

    covariance.py   Eq. 1-2   a Gaussian's value; Sigma = R S S^T R^T from (quat, scale)
    projection.py   Eq. 3     EWA projection into one camera, gsplat's conventions and
                              culling; camera_candidates, render()'s cheap pre-cull
    tiles.py        -         16 x 16 tile lists, front to back (stable depth order)
    composite.py    Eq. 4-5   alpha compositing of semantics and depth, and its
                              backward from T_final
    render.py       Eq. 1-5   all cameras of a rig at once, and render_backward

    validate.py     the entry checks of a set of Gaussians, used by render()
    backend.py      Backend: the per-camera functions render() calls; NUMPY (these
                    files) or NUMBA, and resolve_backend for backend="numpy" |
                    "numba" | "auto"

``fast/`` holds the Numba twins with the same contracts (``fast/__init__.py`` maps each
to its reference), which render(backend="numba") runs.
"""
