"""Viewing occupancy: meshcat scenes, a 127.0.0.1-only server, static pages, image colouring.

    from rwref.viz import OccupancyScene, export_html, MeshcatServer
    from rwref.viz.colors import colorize_semantics, colorize_depth, overlay_sparse_semantics

Files: ``colors.py`` (2D images), ``voxels.py`` (grid -> one InstancedMesh per class),
``diff.py`` (true / false positives / false negatives), ``objects.py`` (ego box, frusta,
captions), ``cameras.py`` (overview / bev / chase presets), ``legend.py`` (legend data and
the page script: legend, ``#hide=``, ``#camera=``), ``commands.py`` (meshcat command dicts
and their msgpack form), ``scene.py`` (panels, animation), ``html_export.py`` (offline
page), ``server.py`` (+ the child ``_loopback_server.py``), ``occ_files.py`` (reading
.npz), ``cli.py`` (``rwref view occ``), ``bev.py`` (bird's-eye pictures of class grids,
for notebooks and reports).
"""

from .colors import colorize_depth, colorize_semantics, overlay_sparse, palette_colors
from .diff import difference_codes, difference_layers
from .html_export import export_html, static_html
from .scene import OccupancyScene
from .server import MeshcatServer
from .voxels import class_layers, instanced_cubes_object, occupied_voxels, voxel_colors

__all__ = ["colorize_depth", "colorize_semantics", "overlay_sparse", "palette_colors",
           "difference_codes", "difference_layers", "export_html", "static_html",
           "OccupancyScene", "MeshcatServer", "class_layers", "instanced_cubes_object",
           "occupied_voxels", "voxel_colors"]
