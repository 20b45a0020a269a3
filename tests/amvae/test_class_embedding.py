import numpy as np
import pytest

from rwref.amvae.class_embedding import (embed_fold_backward, embed_fold_forward, fold_height,
                                         tied_logits_backward, tied_logits_forward, unfold_height)
from rwref.nn.gradcheck import assert_gradcheck


def test_fold_is_height_major_hand_case():
    # o (1, X=1, Y=2, Z=2); table rows are easy to recognise.
    table = np.array([[1.0, 2.0], [10.0, 20.0], [100.0, 200.0]])
    o = np.array([[[[0, 2], [1, 0]]]], np.uint8)
    x, _ = embed_fold_forward(o, table)
    assert x.shape == (1, 4, 1, 2)                     # Z E = 4 channels
    # channel z E + e at column (0, j): voxel (0, j, z)
    assert x[0, :, 0, 0].tolist() == [1, 2, 100, 200]  # j = 0: classes 0 (z=0), 2 (z=1)
    assert x[0, :, 0, 1].tolist() == [10, 20, 1, 2]    # j = 1: classes 1, 0
    assert np.array_equal(fold_height(unfold_height(x, 2)), x)


def test_tied_logits_equal_explicit_dot_products(rng):
    B, X, Y, Z, E, V = 2, 3, 2, 2, 3, 5
    f = rng.standard_normal((B, Z * E, X, Y))
    table = rng.standard_normal((V, E))
    logits, _ = tied_logits_forward(f, table, Z)
    want = np.zeros((B, X, Y, Z, V))
    for b, i, j, z, c in np.ndindex(want.shape):
        want[b, i, j, z, c] = f[b, z * E:(z + 1) * E, i, j] @ table[c]
    np.testing.assert_allclose(logits, want, rtol=1e-12)


def test_gradcheck_embed_fold_table(rng):
    o = rng.integers(0, 4, size=(2, 3, 2, 2))          # repeated classes: scatter-add matters
    table = rng.standard_normal((4, 3))
    assert_gradcheck(lambda table: embed_fold_forward(o, table),
                     lambda dy, c: embed_fold_backward(dy, c), {"table": table})


def test_gradcheck_tied_head(rng):
    f = rng.standard_normal((2, 6, 3, 2))
    table = rng.standard_normal((4, 3))
    assert_gradcheck(lambda f, table: tied_logits_forward(f, table, 2), tied_logits_backward,
                     {"f": f, "table": table})


def test_bad_shapes():
    with pytest.raises(ValueError, match="f: axis 1"):
        tied_logits_forward(np.zeros((1, 5, 2, 2)), np.zeros((3, 2)), 2)
    with pytest.raises(ValueError, match="outside"):
        embed_fold_forward(np.full((1, 2, 2, 2), 3), np.zeros((3, 2)))
