"""``generate_scene``: one synthetic scene as an in-memory ``SceneRecording``.

Deterministic in (seed, scene_index): all randomness comes from
``np.random.default_rng([seed, scene_index])``, drawn in a fixed order
(ego route, then town, then agents); each scene has its own town. The plan
covers at least ``PLAN_HORIZON`` seconds whatever the preset's keyframe count,
so e.g. the smoke preset's 14 keyframes are the first 14 of the tiny preset's 40.

Per keyframe (2 Hz, ``preset.data.keyframes_per_scene`` of them):
1. the ego pose; the agents' poses and their primitives, merged with the
   town's static scenery;
2. six camera images with dense depth and semantics (``camera_render``);
3. the LIDAR_TOP sweep (``lidar``): points, lidarseg labels, per-agent counts;
4. Occ3D semantics on the 200 x 200 x 16 grid at 0.4 m (``occupancy``) and the
   two visibility masks (``visibility``).
Annotations list every agent whose centre is within ``ANNOTATION_RANGE`` of the
ego (bird's eye), with num_lidar_pts = the LiDAR returns on its primitives.
"""

from __future__ import annotations

import time

import numpy as np

from .. import pmath
from ...config import OCC3D_GRID, Preset
from ..recording import AgentState, CameraFrame, Keyframe, LidarFrame, SceneRecording
from ..table_precision import as_written_pose
from .agents import agents_at, spawn_agents
from .camera_render import render_cameras
from .ego import plan_ego
from .layout import TownGeometry, build_town, route_blocks
from .lidar import MIN_RANGE, scan_lidar
from .occupancy import voxelize_world
from .primitives import PrimitiveSet
from .rig import LIDAR_TO_EGO, camera_rig
from .visibility import camera_mask, camera_mask_rays, lidar_mask

__all__ = ["generate_scene", "plan_scene", "KEYFRAME_DT_US", "ANNOTATION_RANGE", "BASE_TIMESTAMP_US"]

KEYFRAME_DT_US = 500_000                 # 2 Hz
BASE_TIMESTAMP_US = 1_600_000_000_000_000
ANNOTATION_RANGE = 80.0                  # m
PLAN_HORIZON = 19.5                      # s: scenes of up to 40 keyframes share their plan


def plan_scene(preset: Preset, seed: int, scene_index: int):
    """The scene's plan without any rendering: (geometry, ego, town, agents, duration).

    ``duration`` is the planned span (s): at least PLAN_HORIZON, so a scene of K
    keyframes is the first K keyframes of the same scene made with more (up to 40).
    """
    if not isinstance(seed, (int, np.integer)) or not isinstance(scene_index, (int, np.integer)):
        raise TypeError(f"seed and scene_index must be integers, got {seed!r}, {scene_index!r}")
    if seed < 0 or scene_index < 0:
        raise ValueError(f"seed and scene_index must be >= 0, got {seed}, {scene_index}")
    num_keyframes = int(preset.data.keyframes_per_scene)
    if num_keyframes < 1:
        raise ValueError(f"preset.data.keyframes_per_scene must be >= 1, got {num_keyframes}")
    rng = np.random.default_rng([int(seed), int(scene_index)])
    # Plan over at least PLAN_HORIZON, so that a shorter scene is the prefix of a longer one.
    duration = max((num_keyframes - 1) * KEYFRAME_DT_US * 1e-6, PLAN_HORIZON)
    geometry = TownGeometry()
    ego = plan_ego(geometry, rng, duration)
    # Force block types only beside the part of the route the ego actually drives.
    driven = [node for node in ego.nodes if node.s_corner <= ego.profile.s[-1]]
    town = build_town(geometry, rng, route_blocks(geometry, driven, ego.start_node, ego.start_dir))
    agents = spawn_agents(town, ego, rng, duration)
    return geometry, ego, town, agents, duration


def _describe(ego, agents, duration) -> str:
    s_end = ego.profile.at([duration])[0][0]
    reached = [n for n in ego.nodes if n.s_corner <= s_end]
    turns = [n.turn for n in reached if n.turn != "straight"]
    stops = sum(1 for s, _ in ego.stops if s <= s_end)
    return (f"synth-town, {duration:.1f} s: ego turns {', '.join(turns) or 'none'}; "
            f"{stops} stop(s); {len(agents)} agents")


def generate_scene(preset: Preset, seed: int, scene_index: int, backend: str = "auto",
                   timings: dict | None = None) -> SceneRecording:
    """Generate scene ``scene_index`` of the synthetic set made with ``seed``.

    ``timings``, if given, accumulates seconds per stage ("plan", "cameras",
    "lidar", "occupancy", "masks", "other").
    """
    clock = {} if timings is None else timings
    tick = time.perf_counter()

    def lap(stage):
        nonlocal tick
        now = time.perf_counter()
        clock[stage] = clock.get(stage, 0.0) + now - tick
        tick = now

    geometry, ego, town, agents, _ = plan_scene(preset, seed, scene_index)
    duration = (preset.data.keyframes_per_scene - 1) * KEYFRAME_DT_US * 1e-6
    cams = camera_rig(preset.images.width, preset.images.height)
    mask_rays = camera_mask_rays(cams)
    paint = geometry.road_paint
    lap("plan")
    keyframes = []
    base = BASE_TIMESTAMP_US + int(scene_index) * 3_600_000_000
    for k in range(preset.data.keyframes_per_scene):
        t = k * KEYFRAME_DT_US * 1e-6
        ego_to_global = as_written_pose(ego.ego_to_global(t))   # exactly what ego_pose.json holds
        dynamic, states = agents_at(agents, t)
        prims = PrimitiveSet.concat(town.scenery, dynamic)
        lap("other")
        cameras = [CameraFrame(spec.name, r.image, spec.K.copy(), spec.cam_to_ego.copy(), r.depth,
                               r.semantics)
                   for spec, r in zip(cams, render_cameras(cams, ego_to_global, prims, paint, backend))]
        lap("cameras")
        scan = scan_lidar(ego_to_global, prims, preset.data.lidar_beams,
                          preset.data.lidar_azimuth_steps, paint, backend)
        lap("lidar")
        semantics = voxelize_world(prims, ego_to_global, OCC3D_GRID, backend=backend)
        lap("occupancy")
        t_hit = np.where(scan.hits.hit & (scan.hits.t >= MIN_RANGE), scan.hits.t, np.inf)
        m_lidar = lidar_mask(scan.origin_ego, scan.dirs_ego, t_hit, semantics, OCC3D_GRID, backend)
        m_camera = camera_mask(cams, semantics, OCC3D_GRID, backend=backend, rays=mask_rays)
        lap("masks")
        counts = np.bincount(scan.inst[scan.inst >= 0], minlength=len(agents))
        ego_xy = ego_to_global[:2, 3]
        annotations = []
        for agent, xy, yaw, vel in states:
            if pmath.hypot(*(xy - ego_xy)) > ANNOTATION_RANGE:
                continue
            annotations.append(AgentState(
                instance_id=int(agent.instance_id), category=agent.category,
                center=np.array([xy[0], xy[1], 0.5 * agent.size[2]]),
                size=np.asarray(agent.size, dtype=np.float64).copy(), yaw=float(yaw),
                velocity=np.asarray(vel, dtype=np.float64).copy(),
                num_lidar_pts=int(counts[agent.instance_id])))
        keyframes.append(Keyframe(
            timestamp_us=base + k * KEYFRAME_DT_US, ego_to_global=ego_to_global,
            cameras=cameras, lidar=LidarFrame(scan.points, scan.labels, LIDAR_TO_EGO.copy()),
            agents=annotations, occ_semantics=semantics, occ_mask_lidar=m_lidar,
            occ_mask_camera=m_camera))
        lap("other")
    return SceneRecording(name="scene-%04d" % (int(scene_index) + 1),
                          description=_describe(ego, agents, duration), location="synth-town",
                          keyframes=keyframes)
