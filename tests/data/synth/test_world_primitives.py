"""The primitive table: index layout, merging, culling, frame changes, validation."""

import numpy as np
import pytest

from rwref.data.synth.ego import pose_matrix
from rwref.data.synth.primitives import PATTERNS, PrimitiveBuilder, PrimitiveSet


def _set(offset=0.0, with_rect=True):
    b = PrimitiveBuilder()
    b.default_ground(27, (0.1, 0.2, 0.3), "grass")
    b.box((offset, 0.0, 1.0), (1.0, 0.5, 1.0), 0.3, 17, inst=1)
    b.cylinder(offset + 5.0, 0.0, 0.0, 2.0, 0.3, 30)
    b.sphere((offset + 9.0, 0.0, 2.0), 1.0, 30)
    if with_rect:
        b.rect(-1.0, -1.0, 1.0, 1.0, 26, pattern="paving")
    return b.build()


def test_index_layout_and_concat():
    a, b = _set(), _set(100.0, with_rect=False)
    assert a.counts == (1, 1, 1, 1) and a.num_primitives == 5 and a.default_ground_index == 4
    np.testing.assert_array_equal(a.raw, [17, 30, 30, 26, 27])
    np.testing.assert_array_equal(a.pattern, [0, 0, 0, PATTERNS["paving"], PATTERNS["grass"]])
    m = PrimitiveSet.concat(a, b)
    assert m.counts == (2, 2, 2, 1)
    # boxes | cylinders | spheres | rects | default: each type block keeps a's before b's.
    np.testing.assert_array_equal(m.raw, [17, 17, 30, 30, 30, 30, 26, 27])
    np.testing.assert_array_equal(m.inst, [1, 1, -1, -1, -1, -1, -1, -1])
    assert m.boxes[1, 0] == 100.0 and m.spheres[1, 0] == 109.0


def test_cull_and_frames():
    s = _set()
    near = s.cull_disc((0.0, 0.0), 3.0)
    assert near.counts == (1, 0, 0, 1) and near.raw[-1] == 27    # the default ground stays
    T = pose_matrix(10.0, 0.0, np.pi / 2)                        # ego at (10, 0) facing +y
    boxes, cyl, sph = s.objects_in_frame(np.linalg.inv(T))
    np.testing.assert_allclose(boxes[0, :3], [0.0, 10.0, 1.0], atol=1e-12)   # to the ego's left
    np.testing.assert_allclose(np.arctan2(boxes[0, 7], boxes[0, 6]), 0.3 - np.pi / 2)
    np.testing.assert_allclose(cyl[0, :2], [0.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(sph[0, :3], [0.0, 1.0, 2.0], atol=1e-12)
    tilted = np.eye(4)
    tilted[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
    with pytest.raises(ValueError, match="about z"):
        s.objects_in_frame(tilted)


def test_builder_validation():
    b = PrimitiveBuilder()
    with pytest.raises(ValueError, match="pattern"):
        b.box((0, 0, 0), (1, 1, 1), 0.0, 17, pattern="zebra")
    with pytest.raises(ValueError, match="0..31"):
        b.sphere((0, 0, 0), 1.0, 40)
    with pytest.raises(ValueError, match="positive"):
        b.box((0, 0, 0), (1, 0, 1), 0.0, 17)
    with pytest.raises(ValueError, match="empty"):
        b.rect(0, 0, 0, 1, 24)
    with pytest.raises(ValueError, match="z1 > z0"):
        b.cylinder(0, 0, 1.0, 1.0, 0.2, 30)
