"""Viewing occupancy: meshcat scenes, a 127.0.0.1-only server, static pages, image colouring.

    from rwref.viz import OccupancyScene, export_html, MeshcatServer
    from rwref.viz.colors import colorize_semantics, colorize_depth, overlay_sparse_semantics

Files: ``colors.py`` (2D images), ``voxels.py`` (grid -> one InstancedMesh),
``commands.py`` (meshcat command dicts and their msgpack form), ``scene.py`` (panels,
ego box, frusta, animation), ``html_export.py`` (offline page), ``server.py`` (+ the child
``_loopback_server.py``), ``occ_files.py`` (reading .npz), ``cli.py`` (``rwref view occ``).
"""

from .colors import colorize_depth, colorize_semantics, overlay_sparse, palette_colors
from .html_export import export_html, static_html
from .scene import OccupancyScene
from .server import MeshcatServer
from .voxels import instanced_cubes_object, occupied_voxels, voxel_colors

__all__ = ["colorize_depth", "colorize_semantics", "overlay_sparse", "palette_colors",
           "export_html", "static_html", "OccupancyScene", "MeshcatServer",
           "instanced_cubes_object", "occupied_voxels", "voxel_colors"]
