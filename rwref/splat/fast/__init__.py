"""The Numba twins of the splatting references in ``rwref.splat``, and their support.

Nothing here is needed to understand the maths: each kernel has the contract of a
NumPy reference one level up (DESIGN.md §3), a parity test ties the two together
(``tests/splat/fast/``), and ``rwref.splat.backend.NUMBA`` is how render() runs them.

Twins of the references

    projection_numba.py          projection.py: project_forward / project_backward
                                 (Eq. 2-3) and render()'s pre-cull camera_candidates
    tiles_numba.py               tiles.py: bin_gaussians, as a counting sort; TileLists,
                                 the bins as the compositor's kernels take them
    composite_numba.py           composite.py: composite_forward (Eq. 4-5), plus the
                                 fast path's out= buffers and check_attributes=False
    composite_numba_backward.py  composite.py: composite_backward's per-tile kernel
    camera_scatter.py            render.py's a[idx] and dst[idx] += src per camera

Support of the Numba compositor (no reference counterpart; each file holds the NumPy
twin of its own kernel, for its test)

    exp_neg.py, exp_neg_numba.py  exp(-s) with plain + and *: the one G both compositors
                                  use, bitwise alike (exp_neg.py is NumPy: composite.py
                                  imports it)
    pixel_box.py                  per Gaussian, the pixel box outside of which alpha < 1/255
    pair_list.py                  the (pixel, G) pairs the forward composited, for the backward
    entry_rows.py                 the backward's race-free per-entry gradient rows and their sum

This ``__init__`` imports nothing, so that ``composite.py`` can import ``exp_neg`` without
Numba.
"""
