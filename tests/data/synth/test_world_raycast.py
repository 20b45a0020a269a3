"""Ray casting against analytic primitives: hand cases, tie rules, backend parity."""

import numpy as np
import pytest

from rwref.data.synth.primitives import PrimitiveBuilder
from rwref.data.synth.raycast import cast_rays, raycast_numba, raycast_numpy, visit_lists


def _one_ray(origin, direction, prims, **kw):
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    return cast_rays(np.array([origin], float), d[None], prims, **kw)


def _world(**extra):
    b = PrimitiveBuilder()
    b.default_ground(27, (0.3, 0.4, 0.2), "grass")               # terrain outside
    b.rect(-50, -50, 50, 50, 24, (0.3, 0.3, 0.3), "asphalt")      # road
    b.rect(0, 0, 5, 5, 26, (0.6, 0.6, 0.6), "paving")             # sidewalk wins (last)
    return b


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ray_down_hits_ground_with_region_label(backend):
    prims = _world().build()
    h = _one_ray((-3.0, 4.0, 10.0), (0, 0, -1), prims, backend=backend)
    assert h.t[0] == pytest.approx(10.0, abs=1e-12)
    assert (h.raw[0], h.occ[0], h.inst[0]) == (24, 11, -1)        # flat.driveable_surface
    np.testing.assert_allclose(h.normal[0], [0, 0, 1])
    # The later rectangle (sidewalk) wins where both cover the point; outside all -> default.
    assert _one_ray((2.0, 2.0, 3.0), (0, 0, -1), prims, backend=backend).occ[0] == 13
    assert _one_ray((80.0, 0.0, 3.0), (0, 0, -1), prims, backend=backend).occ[0] == 14
    # Oblique: from height 2 at 45 degrees down, the ground is sqrt(8) away.
    h = _one_ray((-10.0, -10.0, 2.0), (1, 0, -1), prims, backend=backend)
    assert h.t[0] == pytest.approx(np.sqrt(8.0), abs=1e-12)
    # No volume primitive at all: every sector list exists and is empty.
    lists = visit_lists(prims, np.zeros((3, 3)), np.eye(3), num_bins=16)
    assert len(lists[1]) == 17 and lists[1].max() == 0 and len(lists[4]) == 16
    # Upwards: nothing.
    h = _one_ray((0.0, 0.0, 2.0), (0.3, 0, 1), prims, backend=backend)
    assert h.prim[0] == -1 and np.isinf(h.t[0]) and h.occ[0] == 17


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_ray_into_box_face(backend):
    b = _world()
    b.box((10.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.0, 17, inst=7)
    b.box((0.0, 20.0, 1.0), (1.0, 1.0, 1.0), np.deg2rad(30.0), 23, inst=8)
    prims = b.build()
    h = _one_ray((0.0, 0.0, 1.0), (1, 0, 0), prims, backend=backend)
    assert h.t[0] == pytest.approx(9.0, abs=1e-12)               # the face x = 9
    assert (h.raw[0], h.occ[0], h.inst[0], h.prim[0]) == (17, 4, 7, 0)
    np.testing.assert_allclose(h.normal[0], [-1, 0, 0], atol=1e-12)
    # A yawed box: the ray (along +y) meets the local -y face first? No: in the box frame
    # (yaw 30 deg) the ray is (sin30, cos30); the slab |y'| <= 1 is entered at
    # t = (20 cos30 - 1) / cos30 = 20 - 1 / cos30, with the face normal -y' rotated back.
    h = _one_ray((0.0, 0.0, 1.0), (0, 1, 0), prims, backend=backend)
    assert h.t[0] == pytest.approx(20.0 - 1.0 / np.cos(np.deg2rad(30)), abs=1e-12)
    c, s = np.cos(np.deg2rad(30)), np.sin(np.deg2rad(30))
    np.testing.assert_allclose(h.normal[0], [s, -c, 0.0], atol=1e-12)
    assert h.occ[0] == 10                                          # truck
    # Hitting the top face from above.
    h = _one_ray((10.0, 0.0, 5.0), (0, 0, -1), prims, backend=backend)
    assert h.t[0] == pytest.approx(3.0) and h.normal[0, 2] == pytest.approx(1.0)
    # t_max cuts the hit off.
    h = _one_ray((0.0, 0.0, 1.0), (1, 0, 0), prims, backend=backend, t_max=8.5)
    assert h.prim[0] == -1
    # A ray starting inside a box does not see that box (it would hit the ground instead).
    h = _one_ray((10.0, 0.0, 1.0), (0, 0, -1), prims, backend=backend)
    assert h.occ[0] == 11 and h.t[0] == pytest.approx(1.0)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_cylinder_and_sphere(backend):
    b = _world()
    b.cylinder(0.0, 10.0, 0.0, 3.0, 0.5, 30)
    b.sphere((0.0, -10.0, 2.0), 1.5, 30, inst=3)
    prims = b.build()
    h = _one_ray((0.0, 0.0, 1.0), (0, 1, 0), prims, backend=backend)
    assert h.t[0] == pytest.approx(9.5, abs=1e-12)
    np.testing.assert_allclose(h.normal[0], [0, -1, 0], atol=1e-12)
    h = _one_ray((0.2, 10.0, 8.0), (0, 0, -1), prims, backend=backend)   # onto the top cap
    assert h.t[0] == pytest.approx(5.0) and h.normal[0, 2] == pytest.approx(1.0)
    # Passing just above the cap: no cylinder hit; the ray lands on the far default terrain.
    h = _one_ray((0.0, 10.0, 4.0), (0, 1, -1e-3), prims, backend=backend)
    assert h.raw[0] == 27 and h.t[0] > 3000
    h = _one_ray((0.0, 0.0, 2.0), (0, -1, 0), prims, backend=backend)
    assert h.t[0] == pytest.approx(8.5, abs=1e-12) and h.inst[0] == 3
    np.testing.assert_allclose(h.normal[0], [0, 1, 0], atol=1e-12)


def test_nearest_primitive_wins_and_ties_go_to_smaller_index():
    b = _world()
    b.box((20.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.0, 17, inst=1)   # index 0, farther
    b.box((10.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.0, 23, inst=2)   # index 1, nearer
    b.box((10.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.0, 16, inst=3)   # index 2, identical to 1
    prims = b.build()
    for backend in ("numba", "numpy"):
        h = _one_ray((0.0, 0.0, 1.0), (1, 0, 0), prims, backend=backend)
        assert h.prim[0] == 1 and h.inst[0] == 2


def _random_world(rng, n=25):
    b = _world()
    for i in range(n):
        b.box(np.r_[rng.uniform(-25, 25, 2), rng.uniform(0.5, 3)], rng.uniform(0.3, 3, 3),
              rng.uniform(-3, 3), 17, i)
        b.cylinder(*rng.uniform(-25, 25, 2), 0.0, rng.uniform(1, 6), rng.uniform(0.15, 2), 30)
        b.sphere(np.r_[rng.uniform(-25, 25, 2), rng.uniform(1, 5)], rng.uniform(0.3, 2.5), 30)
    for _ in range(6):
        x, y = rng.uniform(-30, 30, 2)
        b.rect(x, y, x + rng.uniform(1, 20), y + rng.uniform(1, 20), int(rng.integers(24, 28)))
    return b.build()


@pytest.mark.parametrize("origins_kind", ["one", "three", "many"])
def test_numba_numpy_parity(rng, origins_kind):
    prims = _random_world(rng)
    R = 600
    origins = np.tile([1.0, -2.0, 1.6], (R, 1))
    if origins_kind == "three":           # three cameras: sector lists around each origin
        origins[200:400, :2] += [4.0, 1.0]
        origins[400:, :2] += [-3.0, 5.0]
    elif origins_kind == "many":          # every ray its own origin: one shared list
        origins[:, :2] += rng.normal(scale=3.0, size=(R, 2))
    dirs = rng.normal(size=(R, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    a = cast_rays(origins, dirs, prims, backend="numba", num_bins=64)
    b = cast_rays(origins, dirs, prims, backend="numpy")
    assert 0.3 < a.hit.mean() < 1.0
    np.testing.assert_array_equal(a.prim, b.prim)
    np.testing.assert_allclose(a.t[a.hit], b.t[b.hit], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.normal, b.normal, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.raw, b.raw)
    # Same answer with one visiting list for everything, through the raw kernels.
    lists = visit_lists(prims, origins, dirs, max_origins=0)
    assert len(lists[4]) == 1
    args = (origins, dirs, np.full(R, np.inf), prims.boxes, prims.cylinders, prims.spheres,
            prims.rects, *lists)
    t1, p1, n1 = raycast_numba(*args)
    t2, p2, n2 = raycast_numpy(*args)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(p1, a.prim)


def test_azimuth_sectors_list_every_reachable_primitive(rng):
    """A primitive missing from a sector's list would be invisible to that sector's rays."""
    prims = _random_world(rng, n=40)
    ref = np.array([0.5, 0.5])
    phi = np.linspace(-np.pi, np.pi, 2001)
    dirs = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], 1)
    origins = np.tile([ref[0], ref[1], 1.6], (len(dirs), 1))
    ray_list, start, items, keys, list_ref, _ = visit_lists(prims, origins, dirs, 32)
    np.testing.assert_array_equal(list_ref, np.tile(ref, (32, 1)))
    centres, radii, _, _ = prims.object_bounds()
    for r in range(len(phi)):
        listed = set(items[start[ray_list[r]]:start[ray_list[r] + 1]].tolist())
        # Every circle the horizontal ray passes through must be listed.
        v = centres - ref
        along = v @ dirs[r, :2]
        perp = np.abs(v[:, 0] * dirs[r, 1] - v[:, 1] * dirs[r, 0])
        crossed = np.flatnonzero(((along > 0) & (perp <= radii)) | (np.hypot(*v.T) <= radii))
        assert set(crossed.tolist()) <= listed
    for b in range(32):
        assert np.all(np.diff(keys[start[b]:start[b + 1]]) >= 0)     # nearest first


def test_bad_inputs_are_rejected():
    prims = _world().build()
    with pytest.raises(ValueError, match="unit"):
        cast_rays(np.zeros((1, 3)), np.array([[0.0, 0.0, -2.0]]), prims)
    with pytest.raises(ValueError, match="R, 3"):
        cast_rays(np.zeros((2, 3)), np.zeros((3, 3)), prims)
    with pytest.raises(ValueError, match="non-finite"):
        cast_rays(np.full((1, 3), np.nan), np.array([[0.0, 0.0, -1.0]]), prims)
    with pytest.raises(ValueError, match="backend"):
        cast_rays(np.zeros((1, 3)), np.array([[0.0, 0.0, -1.0]]), prims, backend="cuda")
