"""The deterministic synthetic driving world ("synth-town").

A small town of analytic primitives (labelled ground rectangles on z = 0,
yawed boxes, vertical cylinders and spheres), agents driving and walking on it,
an ego car with the nuScenes sensor rig, and exact ray casting for the sensors:

    layout.py         the town: roads, sidewalks, blocks, buildings, trees, lamps
    path.py           lane paths on the road grid: straight lines joined by arcs
    speed.py          speed profiles along a path (cruise changes, turns, stops)
    ego.py            the ego route and its poses at the 2 Hz keyframes
    shapes.py         agent categories: nuScenes sizes and their primitive shapes
    agents.py         parked/moving vehicles, cyclists, pedestrians, static objects
    primitives.py     the primitive table the ray caster and the voxeliser read
    rig.py            the six cameras and LIDAR_TOP (extrinsics and intrinsics)
    raycast.py        ray casting against the primitives (Numba + NumPy twin)
    camera_render.py  RGB images, dense depth and dense semantics
    lidar.py          the LIDAR_TOP scan with per-point lidarseg labels
    occupancy.py      Occ3D semantics by voxelising the primitives (Numba + twin)
    visibility.py     mask_lidar / mask_camera by 3D DDA traversal (Numba + twin)
    generate.py       generate_scene(preset, seed, scene_index) -> SceneRecording

Everything is deterministic given ``(seed, scene_index)``. No equation of the
paper lives here; the frames, grid and class conventions are DESIGN.md §4.
The hot loops (ray casting, voxelising, DDA traversal) are Numba kernels, each
with a NumPy twin of the same signature and a parity test; with the JIT
disabled (``NUMBA_DISABLE_JIT=1``) ``backend="auto"`` uses the twins
(``rwref.core.backend``).
"""

from .generate import generate_scene

__all__ = ["generate_scene"]
