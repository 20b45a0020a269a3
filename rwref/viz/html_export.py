"""A self-contained static page of a scene: works offline, with no server running.

meshcat's own ``static_html()`` (``meshcat/servers/zmqserver.py``, the "get_scene"
command) writes one page holding

1. the whole viewer bundle ``meshcat/viewer/dist/main.min.js`` inline in a <script>,
2. ``var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"))``,
3. every scene command, msgpack-encoded and base64-encoded, each replayed with
   ``fetch("data:application/octet-binary;base64,...")`` then
   ``viewer.handle_command_bytearray(new Uint8Array(buffer))``.

We do the same with two changes: the base64 strings are decoded synchronously with
``atob`` instead of ``fetch`` (``fetch`` resolves asynchronously, so nothing would
guarantee that an animation command runs after the objects it animates), and the page
carries rwref's overlay script (``legend.py``): the class legend, ``#hide=car,truck``
and ``#camera=bev|chase|overview`` in the URL fragment. The overlay is installed before
the commands are replayed, so it sees every node as it appears.

The page also carries a Content-Security-Policy that forbids every network request,
so "works offline" is enforced by the browser rather than merely hoped for. The only
"http" strings in the page are the XHTML namespace inside three.js
(``document.createElementNS("http://www.w3.org/1999/xhtml", ...)``), which is a name,
not a request. (The bundle also holds a ``ws://${location.host}`` template in
``Viewer.connect()``, which a static page never calls.)
"""

from __future__ import annotations

import base64
import html
import importlib.util
import os

from ..core.atomic import atomic_path

from .commands import pack_command
from .legend import overlay_html

__all__ = ["export_html", "static_html", "meshcat_bundle_path"]

# No network of any kind: scripts and styles only inline, images and fetches only data:/blob:.
_CSP = ("default-src 'none'; script-src 'unsafe-inline'; "
        "style-src 'unsafe-inline'; img-src data: blob:; connect-src data: blob:; "
        "worker-src blob:")

_PAGE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<meta http-equiv="Content-Security-Policy" content="{csp}">
<title>{title}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<script>
{bundle}
</script>
{overlay}
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var rwref = rwrefOverlay(viewer);
var rwrefCommands = [
{commands}
];
function rwrefDecodeBase64(text) {{
  var binary = atob(text);
  var bytes = new Uint8Array(binary.length);
  for (var i = 0; i < binary.length; i++) bytes[i] = binary.charCodeAt(i);
  return bytes;
}}
for (var i = 0; i < rwrefCommands.length; i++) {{
  viewer.handle_command_bytearray(rwrefDecodeBase64(rwrefCommands[i]));
}}
rwref.refresh();
</script>
</body>
</html>
"""


def meshcat_bundle_path() -> str:
    """Path of meshcat's bundled viewer (three.js included), found without importing meshcat."""
    spec = importlib.util.find_spec("meshcat")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("meshcat is not installed; it provides the viewer's JavaScript")
    path = os.path.join(list(spec.submodule_search_locations)[0], "viewer", "dist", "main.min.js")
    if not os.path.isfile(path):
        raise RuntimeError(f"meshcat's viewer bundle is missing: {path}")
    return path


def _commands_of(scene) -> list:
    if hasattr(scene, "commands"):
        return scene.commands()
    if isinstance(scene, (list, tuple)):
        return list(scene)
    raise TypeError(f"scene: expected an OccupancyScene or a list of commands, got "
                    f"{type(scene).__name__}")


def static_html(scene, title: str = "rwref occupancy") -> str:
    """The page as a string (``scene``: an OccupancyScene or a list of command dicts)."""
    cmds = _commands_of(scene)
    with open(meshcat_bundle_path(), encoding="utf-8") as f:
        bundle = f.read()
    # A literal "</script" inside the bundle would end the <script> element early.
    bundle = bundle.replace("</script", "<\\/script")
    encoded = ",\n".join('"' + base64.b64encode(pack_command(c)).decode("ascii") + '"'
                         for c in cmds)
    return _PAGE.format(csp=_CSP, title=html.escape(title), bundle=bundle, commands=encoded,
                        overlay=overlay_html())


def export_html(scene, path, title: str = "rwref occupancy") -> str:
    """Write the static page to ``path`` atomically (never a half-written file); returns path."""
    page = static_html(scene, title)       # build everything first: a failure writes nothing
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(page)
        # mkstemp creates 0600 files; a page is meant to be shared, so use the umask default.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
    return os.fspath(path)
