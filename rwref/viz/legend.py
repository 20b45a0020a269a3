"""The class legend, and the page script that draws it over the meshcat viewer.

meshcat's Python API can only add objects to the 3D scene, and a legend drawn as text
planes in the scene turns and shrinks with the view. So the legend is HTML, drawn by a
small script (``OVERLAY_JS``) on the page that hosts the viewer:

* the static page (``html_export.py``) inlines it after meshcat's bundle;
* the live viewer's page is served by rwref's loopback server (``_loopback_server.py``):
  meshcat's own ``index.html`` with the same script added (``live_page``).

The script learns what to show from the scene itself: ``OccupancyScene.commands()`` sets
``userData.rwref`` on the node ``/meshcat/rwref`` (a plain ``set_property``) to
``{"legend": [...], "notes": [...], "cameras": {...}, "camera": name}``. meshcat's server
stores that property and replays it to every browser that connects later, so the live
legend needs no channel of its own. On a stock meshcat page the property is inert.

The script also reads the page's URL fragment, so views can be linked (and screenshot
tests need no clicks):

    page.html#hide=car,truck          hide these classes (or difference outcomes, e.g.
                                      false_positive) in every panel
    page.html#camera=bev              start from a camera preset (overview | bev | chase)

Hiding works on the scene nodes ``/meshcat/rwref/<panel>/<class>``, the same nodes the
meshcat control panel lists, so the legend, the fragment and the control panel's
checkboxes always agree. Clicking a legend row toggles its class in every panel. A
hidden class keeps its row, with a hollow swatch, so the picture loses its colour.
"""

from __future__ import annotations

import numpy as np

from ..data.classes import OCC3D_CLASSES

from .diff import OUTCOME_COLORS, OUTCOMES

__all__ = ["legend_entries", "OVERLAY_CSS", "OVERLAY_JS", "overlay_html", "live_page",
           "CLASS_GROUP", "DIFF_GROUP", "DIFF_NOTE"]

CLASS_GROUP = "classes"
DIFF_GROUP = "prediction vs ground truth"
DIFF_NOTE = "half boxes: wrong class (FP above, FN below)"


def legend_entries(class_ids, palette: np.ndarray, with_difference: bool = False) -> list:
    """Legend rows: the given classes (ascending id), then the three difference outcomes.

    Each row is ``{"name": scene node name, "label": shown text, "group": heading,
    "color": [r, g, b] 0..255}``.
    """
    rows = [{"name": OCC3D_CLASSES[c], "label": OCC3D_CLASSES[c].replace("_", " "),
             "group": CLASS_GROUP, "color": [int(v) for v in palette[c]]}
            for c in sorted({int(c) for c in class_ids})]
    if with_difference:
        rows += [{"name": o, "label": o.replace("_", " "), "group": DIFF_GROUP,
                  "color": list(OUTCOME_COLORS[o])} for o in OUTCOMES]
    return rows


OVERLAY_CSS = """
#rwref-legend { position: absolute; left: 8px; top: 8px; z-index: 10; display: none;
  background: rgba(255, 255, 255, 0.9); border: 1px solid #888; border-radius: 4px;
  padding: 6px 9px; font: 13px/1.4 sans-serif; color: #111; user-select: none;
  max-height: calc(100vh - 34px); overflow-y: auto; }
.rwref-legend-title { font-weight: bold; margin-top: 3px; }
.rwref-legend-row { cursor: pointer; white-space: nowrap; }
.rwref-legend-note { color: #444; font-size: 11px; white-space: nowrap; }
.rwref-swatch { display: inline-block; width: 16px; height: 16px; margin-right: 6px;
  vertical-align: -3px; border: 1px solid #444; box-sizing: border-box; }
.rwref-hidden { color: #999; text-decoration: line-through; }
.rwref-hidden .rwref-swatch { background: transparent !important; border-color: #aaa; }
"""

# Reads only documented-by-source fields of meshcat 0.3.2's viewer (viewer/src/index.js):
# viewer.scene_tree (SceneNode: .children, .object, .folder, .vis_controller),
# viewer.camera, viewer.controls (three.js OrbitControls), viewer.set_dirty().
OVERLAY_JS = r"""
function rwrefOverlay(viewer) {
  "use strict";
  var box = document.createElement("div");
  box.id = "rwref-legend";
  document.body.appendChild(box);
  var builtFor = null, rows = {}, cameraKey = null, hideKey = null, hideDone = new WeakSet();
  var busy = false;

  function params() { return new URLSearchParams(location.hash.replace(/^#/, "")); }
  function hiddenNames() {
    var h = params().get("hide");
    // names as in the control panel; the legend's labels ("driveable surface") work too
    return h ? h.split(",").map(function (s) { return s.trim().replace(/ +/g, "_"); })
                           .filter(Boolean) : [];
  }
  function root() {
    var node = viewer.scene_tree, path = ["meshcat", "rwref"];
    for (var i = 0; i < path.length && node; i++) node = node.children[path[i]];
    return node || null;
  }
  function info() {
    var r = root();
    return (r && r.object.userData && r.object.userData.rwref) || null;
  }
  function nodesOf(name) {                       // /meshcat/rwref/<panel>/<name>, every panel
    var r = root(), out = [];
    if (!r) return out;
    for (var p in r.children) {
      var c = r.children[p].children[name];
      if (c) out.push(c);
    }
    return out;
  }
  function setVisible(node, shown) {            // what meshcat's own checkbox does
    node.object.visible = shown;
    node.vis_controller.updateDisplay();
    node.folder.domElement.classList.toggle("meshcat-hidden-scene-element", !shown);
  }
  function isShown(name) { return nodesOf(name).some(function (n) { return n.object.visible; }); }
  function setShown(name, shown) {
    nodesOf(name).forEach(function (n) { setVisible(n, shown); });
    viewer.set_dirty();
  }

  function build(inf) {
    if (inf === builtFor) return;               // userData is replaced, never edited
    builtFor = inf;
    rows = {};
    box.textContent = "";
    var group = null;
    (inf.legend || []).forEach(function (e) {
      if (e.group !== group) {
        group = e.group;
        var t = document.createElement("div");
        t.className = "rwref-legend-title";
        t.textContent = group;
        box.appendChild(t);
      }
      var row = document.createElement("div"), sw = document.createElement("span");
      row.className = "rwref-legend-row";
      row.title = "click to hide or show (#hide=" + e.name + ")";
      sw.className = "rwref-swatch";
      sw.style.backgroundColor = "rgb(" + e.color.join(",") + ")";
      row.appendChild(sw);
      row.appendChild(document.createTextNode(e.label));
      row.addEventListener("click", function () { setShown(e.name, !isShown(e.name)); });
      box.appendChild(row);
      rows[e.name] = row;
    });
    (inf.notes || []).forEach(function (text) {
      var n = document.createElement("div");
      n.className = "rwref-legend-note";
      n.textContent = text;
      box.appendChild(n);
    });
    box.style.display = (inf.legend && inf.legend.length) ? "block" : "none";
  }

  function applyCamera(inf) {
    var name = params().get("camera") || inf.camera;
    var cam = inf.cameras && inf.cameras[name];
    if (!cam) return;
    var key = name + JSON.stringify(cam);
    if (key === cameraKey) return;              // set once: then the user's orbiting rules
    cameraKey = key;
    var p = cam.position, t = cam.target;
    // The camera's parent frame is three.js' world: meshcat (x, y, z) is (x, z, -y) there.
    viewer.camera.position.set(p[0], p[2], -p[1]);
    viewer.controls.target.set(t[0], t[2], -t[1]);
    viewer.controls.update();
  }

  function applyHide(inf) {
    var names = hiddenNames(), key = names.join(",");
    if (key !== hideKey) {                     // a new fragment: show all, then hide its list
      if (hideKey !== null) (inf.legend || []).forEach(function (e) { setShown(e.name, true); });
      hideKey = key;
      hideDone = new WeakSet();
    }
    names.forEach(function (name) {            // live pages receive nodes over time
      nodesOf(name).forEach(function (n) {
        if (!hideDone.has(n)) { hideDone.add(n); setVisible(n, false); }
      });
    });
  }

  function refresh() {
    if (busy) return;
    busy = true;
    try {
      var inf = info();
      if (!inf) return;
      build(inf);
      applyCamera(inf);
      applyHide(inf);
      for (var name in rows) {
        var hidden = !isShown(name);
        if (rows[name].classList.contains("rwref-hidden") !== hidden)
          rows[name].classList.toggle("rwref-hidden", hidden);
      }
    } finally {
      busy = false;
    }
  }

  // Every command, control-panel click and animation step ends in set_dirty(), so the
  // overlay catches up right there, before the next frame is drawn. (Not in a timer: a
  // page can receive websocket messages and draw frames while its timers are held back,
  // as in a headless screenshot once the virtual time budget is spent.)
  var setDirty = viewer.set_dirty.bind(viewer);
  viewer.set_dirty = function () { setDirty(); refresh(); };
  window.addEventListener("hashchange", function () { refresh(); setDirty(); });
  refresh();
  return {refresh: refresh, setShown: setShown, isShown: isShown};
}
"""


def overlay_html() -> str:
    """The <style> and <script> defining ``rwrefOverlay`` (call it with the viewer)."""
    return f"<style>{OVERLAY_CSS}</style>\n<script>{OVERLAY_JS}</script>\n"


def live_page(index_html: str) -> str:
    """meshcat's ``index.html`` with the overlay added after its viewer is created."""
    tail = "</body>"
    if tail not in index_html or "var viewer = new MeshCat.Viewer" not in index_html:
        raise ValueError("meshcat's index.html has an unexpected layout; cannot add the legend")
    snippet = overlay_html() + "<script>var rwref = rwrefOverlay(viewer);</script>\n"
    head, _, rest = index_html.rpartition(tail)
    return head + snippet + tail + rest
