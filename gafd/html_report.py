"""``report.html``: one self-contained page of a design, with an orbitable 3D view (issue 16).

The page opens from the folder with no server and no network: the viewer's JavaScript is inlined
and the 3D scene (a GLB) and the pictures (PNG) are embedded as base64. It shows

- the 3D view: both fingers at the design position and every part at its grasp (gripper frame,
  mm, z up), the contact patches of each part on each finger in that part's colour; a toggle per
  part (shows or hides the part and its patches) and the jaw position (open: each finger's mount
  face at half the gripper's full opening from the TCP; closed on a part: at that part's grasp);
  drag to turn, wheel to zoom, right-drag to pan;
- the per-part table (epsilon, Ap / As, clash, pick result and holding force once validated),
  the finger table, the print checks (:mod:`gafd.printcheck`) and the pictures.

The JavaScript is three.js r140 with its TrackballControls and GLTFLoader (MIT licence,
Copyright 2010-2022 three.js authors), exactly as the trimesh package bundles it for
``trimesh.viewer.notebook.scene_to_html`` (``trimesh/resources/templates/viewer.zip``; trimesh is
MIT licensed too): read from the installed trimesh, so nothing is downloaded and no copy is kept
in this repository; the page carries both licences in a comment. The page's own script drives it.

For a page whose state a test can set without clicking, the URL fragment ``#click=ID,ID`` clicks
those controls once the scene is shown (``part-0`` ... the part toggles, ``jaw-open``,
``jaw-closed-0`` ...); ``document.body.dataset.gafdReady`` is ``"1"`` after the first frame.

:func:`write_report_html` writes the page; :func:`viewer_scene` makes the scene of a design;
:func:`embedded_scene` reads the scene back from a page (``gafd validate`` rewrites the page with
the pick results without the design object).
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import trimesh

from gafd.errors import GafdError
from gafd.grasp_set import JAWS
from gafd.io import write_bytes_atomic

__all__ = ["PART_COLORS", "embedded_scene", "viewer_js", "viewer_scene", "write_report_html"]

#: colour of part i (and of its contact patches), cycling
PART_COLORS: tuple[str, ...] = ("#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf", "#7f7f7f")
FINGER_COLORS = {"left": "#3373cc", "right": "#e68026"}
_MARKER = "var camera,controls,scene,renderer,tracklight;"
_LICENCE = """/*
 * three.js r140 with TrackballControls and GLTFLoader: MIT License, Copyright 2010-2022 three.js
 * authors (https://threejs.org, the @license header below). Taken unchanged from the trimesh
 * package's bundled viewer (trimesh/resources/templates/viewer.zip, trimesh %s, MIT License,
 * Copyright (c) 2023 Michael Dawson-Haggerty).
 * Permission is hereby granted, free of charge, to any person obtaining a copy of this software
 * and associated documentation files, to deal in the Software without restriction, subject to the
 * condition that the above copyright notice and this permission notice be included in all copies
 * or substantial portions of the Software. THE SOFTWARE IS PROVIDED "AS IS", WITHOUT WARRANTY OF
 * ANY KIND.
 */
"""


def viewer_js() -> str:
    """three.js, TrackballControls and GLTFLoader as one script, with their licence comment.

    Raises:
        GafdError: the installed trimesh does not bundle the viewer as expected.
    """
    from trimesh import resources

    try:
        with zipfile.ZipFile(io.BytesIO(resources.get_bytes("templates/viewer.zip"))) as z:
            page = z.read("viewer.html.template").decode("utf-8")
    except (OSError, KeyError, zipfile.BadZipFile) as e:
        raise GafdError(f"report.html: trimesh {trimesh.__version__} has no bundled three.js viewer ({e})") from None
    start = page.find("<script>")
    end = page.find(_MARKER)
    if start < 0 or end < 0 or "THREE.GLTFLoader=" not in page[start:end] or "THREE.TrackballControls" not in page[start:end]:
        raise GafdError(f"report.html: the three.js viewer bundled with trimesh {trimesh.__version__} is not the expected one")
    return _LICENCE % trimesh.__version__ + page[start + len("<script>"):end]


def _patch_mesh(points: np.ndarray, normal_x: float, res: float) -> trimesh.Trimesh | None:
    """Squares of side ``res`` in the y-z plane at ``points`` (n, 3), facing ``normal_x``."""
    if len(points) == 0:
        return None
    h = 0.5 * res
    corners = np.array([[0, -h, -h], [0, h, -h], [0, h, h], [0, -h, h]], dtype=np.float64)
    v = (points[:, None, :] + corners[None]).reshape(-1, 3)
    base = 4 * np.arange(len(points))[:, None]
    quad = np.array([[0, 1, 2], [0, 2, 3]]) if normal_x > 0 else np.array([[0, 2, 1], [0, 3, 2]])
    f = (base[:, None, :] + quad[None]).reshape(-1, 3)
    return trimesh.Trimesh(v, f, process=False)


def viewer_scene(design) -> tuple[bytes, dict]:
    """The 3D scene of a built design and what the page needs to move it.

    Args:
        design: a :class:`gafd.pipeline.Design` with fingers.

    Returns:
        ``(glb, meta)``: the GLB bytes (nodes ``finger_left``, ``finger_right`` at the design
        position; ``part_<i>``, the part in its grasp; ``patch_<i>_<jaw>``, where part i touches
        that finger, on the finger at the design position) and ``meta`` (``parts``: name, colour
        and the closed jaw shift ``closed_dx_mm`` per jaw; ``open_dx_mm`` per jaw; ``fingers``:
        jaw -> colour), gripper frame, mm.
    """
    from gafd.render import contact_nodes

    scene = trimesh.Scene()
    fingers = dict(design.fingers)
    for jaw, f in fingers.items():
        scene.add_geometry(f.mesh, node_name=f"finger_{jaw}", geom_name=f"finger_{jaw}")
    gripper = design.prepared.gripper
    d_open = 0.5 * (float(gripper.min_opening_mm) + float(gripper.stroke_mm))
    meta: dict = {"parts": [], "fingers": {j: FINGER_COLORS[j] for j in fingers}, "open_dx_mm": {}}
    for jaw, f in fingers.items():
        sgn = JAWS[jaw]
        meta["open_dx_mm"][jaw] = float(sgn * (d_open - sgn * float(f.mount_x_mm)))
    for i, name in enumerate(design.parts):
        placed = design.placed(name)
        scene.add_geometry(placed["part"], node_name=f"part_{i}", geom_name=f"part_{i}")
        closed: dict[str, float] = {}
        if design.merged is not None:
            for jaw, sgn in JAWS.items():
                if jaw not in fingers:
                    continue
                adv = float(design.merged.parts[name].after[jaw].advance_mm)
                closed[jaw] = float(-sgn * adv) if np.isfinite(adv) else 0.0
                tip = design.merged.fingertip(jaw)
                mask = contact_nodes(design, name, jaw)
                ii, jj = np.nonzero(mask)
                u = tip.surface[ii, jj]
                pts = np.column_stack([-tip.jaw * u - tip.jaw * 0.05, tip.y[ii], tip.z[jj]])  # 0.05 mm toward the part
                patch = _patch_mesh(pts, float(-tip.jaw), float(tip.res_mm))
                if patch is not None:
                    scene.add_geometry(patch, node_name=f"patch_{i}_{jaw}", geom_name=f"patch_{i}_{jaw}")
        meta["parts"].append({"name": str(name), "color": PART_COLORS[i % len(PART_COLORS)], "closed_dx_mm": closed})
    return scene.export(file_type="glb"), meta


_SCENE_RE = re.compile(r'<script type="application/octet-stream" id="gafd-glb">([A-Za-z0-9+/=]*)</script>')
_META_RE = re.compile(r'<script type="application/json" id="gafd-meta">(.*?)</script>', re.S)


def embedded_scene(page: Path | str) -> tuple[bytes, dict] | None:
    """The ``(glb, meta)`` embedded in a ``report.html`` written here; None when it has none."""
    try:
        text = Path(page).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    g, m = _SCENE_RE.search(text), _META_RE.search(text)
    if g is None or m is None:
        return None
    try:
        return base64.b64decode(g.group(1)), json.loads(m.group(1).replace("<\\/", "</"))
    except (ValueError, json.JSONDecodeError):
        return None


def _e(x: object) -> str:
    return html.escape(str(x), quote=True)


def _f(x: object, fmt: str = ".3f") -> str:
    try:
        v = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return "-"
    return format(v, fmt) if np.isfinite(v) else "-"


def _parts_table(report: Mapping, colors: Mapping[str, str]) -> str:
    rows = []
    for p in report.get("parts", []) or []:
        if not isinstance(p, Mapping):
            continue
        c = p.get("contact", {}) or {}
        left, right = c.get("left", {}) or {}, c.get("right", {}) or {}
        sim = p.get("sim")
        if sim:
            pick = ("ok" if sim.get("success") else "failed")
            hold = _f(sim.get("holding_force_N"), ".1f")
        else:
            pick, hold = "not run", "-"
        clash = p.get("clash", {}) or {}
        cf = p.get("collision_free")
        clash_txt = "-" if cf is None else ("free" if cf else "clash") + (
            f" ({_e(clash.get('reason') or '')})" if clash.get("reason") else "")
        name = str(p.get("name", ""))
        sw = f'<span class="sw" style="background:{_e(colors.get(name, "#999"))}"></span>'
        rows.append(
            f"<tr><td>{sw}{_e(name)}</td><td>{_f(p.get('mass_kg'))}</td><td>{_e(p.get('contact_model', '-'))}</td>"
            f"<td>{_f((p.get('grasp') or {}).get('epsilon'), '.4f')}</td><td>{_f(p.get('epsilon_final'), '.4f')}</td>"
            f"<td>{_f(left.get('Ap_mm2'), '.0f')} / {_f(right.get('Ap_mm2'), '.0f')}</td>"
            f"<td>{_f(left.get('As_mm2'), '.0f')} / {_f(right.get('As_mm2'), '.0f')}</td>"
            f"<td>{clash_txt}</td><td class=\"{'bad' if sim and not sim.get('success') else ''}\">{pick}</td><td>{hold}</td></tr>")
    head = ("<tr><th>part</th><th>mass kg</th><th>contact</th><th>epsilon grasp</th><th>epsilon final</th>"
            "<th>Ap L / R mm&sup2;</th><th>As L / R mm&sup2;</th><th>clash</th><th>pick</th><th>holding force N</th></tr>")
    return f'<table id="parts-table">{head}{"".join(rows)}</table>'


def _fingers_table(report: Mapping) -> str:
    pc = (report.get("print_check") or {}).get("fingers", {}) or {}
    rows = []
    for jaw, f in (report.get("fingers") or {}).items():
        if not isinstance(f, Mapping):
            continue
        c = pc.get(jaw) or {}
        verdict = "-" if not c else ("pass" if c.get("ok") else "fails " + ", ".join(map(str, c.get("failed", []))))
        rows.append(f"<tr><td>{_e(jaw)}</td><td>{_f(f.get('volume_mm3'), '.0f')}</td><td>{_f(f.get('mass_g'), '.1f')}</td>"
                    f"<td>{_f(f.get('finger_length_mm'), '.1f')}</td><td>{_f(f.get('tip_deflection_mm'), '.3f')}</td>"
                    f"<td>{_e(f.get('watertight'))}</td><td class=\"{'bad' if c and not c.get('ok') else ''}\">{_e(verdict)}</td></tr>")
    head = ("<tr><th>finger</th><th>volume mm&sup3;</th><th>mass g</th><th>length mm</th><th>tip deflection mm</th>"
            "<th>watertight</th><th>print checks</th></tr>")
    return f'<table id="fingers-table">{head}{"".join(rows)}</table>'


def _print_table(report: Mapping) -> str:
    block = report.get("print_check") or {}
    if not block:
        return ""

    def cell(d: Mapping, text: str) -> str:
        ok = d.get("ok")
        return f'<td class="{"bad" if ok is False else ""}">{"pass" if ok else "FAIL" if ok is False else "-"} {_e(text)}</td>'

    rows = []
    for jaw, c in (block.get("fingers") or {}).items():
        w, o, n = c.get("wall", {}), c.get("overhang", {}), c.get("neck", {})
        wall = f"{_f(w.get('min_mm'))} mm (rule {w.get('rule_mm')} mm) at {w.get('at_mm')}"
        worst = f", steepest {_f(o.get('worst_deg'), '.0f')}°" if o.get("worst_deg") is not None else ""
        kept = f", {_f(o.get('kept_mm2'), '.1f')} mm² of it on contact patches" if o.get("kept_mm2") else ""
        over = f"{_f(o.get('area_mm2'), '.1f')} mm² with {o.get('build_up')} up{worst}{kept}"
        neck = f"{_f(n.get('max_MPa'), '.1f')} MPa of {_f(n.get('allowed_MPa'), '.1f')} at z {_f(n.get('at_z_mm'), '.1f')} mm"
        rows.append(f"<tr><td>{_e(jaw)}</td>{cell(w, wall)}{cell(o, over)}{cell(n, neck)}</tr>")
    p = block.get("payload") or {}
    flags = "".join(f"<li>{_e(x)}</li>" for x in block.get("flags", []))
    r = block.get("rules", {})
    return (f'<h2>Print checks</h2><p>Material {_e(r.get("material"))}: walls at least {_e(r.get("min_wall_mm"))} mm, '
            f'overhangs at most {_e(r.get("max_overhang_deg"))}&deg; from the vertical, strength {_e(r.get("tensile_strength_MPa"))} MPa '
            f'/ {_e(r.get("safety_factor"))}, grip force {_e(r.get("grip_force_N"))} N.</p>'
            f'<table id="print-table"><tr><th>finger</th><th>thinnest wall</th><th>unsupported overhang</th><th>neck stress</th></tr>'
            f'{"".join(rows)}</table><p class="{"bad" if p.get("ok") is False else ""}">Payload: {"pass" if p.get("ok") else "FAIL"}, '
            f'fingers {_f(p.get("fingers_kg"))} kg + heaviest part {_f(p.get("part_kg"))} kg = {_f(p.get("total_kg"))} kg '
            f'of {_e(p.get("payload_kg"))} kg.</p>' + (f'<ul id="print-flags">{flags}</ul>' if flags else ""))


_CSS = """body{font:14px/1.4 system-ui,sans-serif;margin:0 16px 32px;color:#222}h1{font-size:20px}h2{font-size:16px;margin-top:24px}
#view{display:flex;gap:12px;align-items:flex-start}#canvas-box{width:720px;height:480px;border:1px solid #ccc;background:#fff}
#controls{min-width:200px}#controls label{display:block;margin:2px 0}table{border-collapse:collapse;margin:8px 0}
td,th{border:1px solid #ccc;padding:3px 6px;text-align:right}th{background:#f3f3f3}td:first-child{text-align:left}
.sw{display:inline-block;width:10px;height:10px;margin-right:5px;border-radius:2px}.bad{color:#b00020;font-weight:600}
figure{display:inline-block;margin:6px}figure img{max-width:480px;border:1px solid #ddd}figcaption{font-size:12px;color:#555}"""

_APP = r"""
(function(){
'use strict';
var meta = JSON.parse(document.getElementById('gafd-meta').textContent);
var b64 = document.getElementById('gafd-glb').textContent;
var box = document.getElementById('canvas-box');
var renderer = new THREE.WebGLRenderer({antialias: true, preserveDrawingBuffer: true});
renderer.setPixelRatio(window.devicePixelRatio || 1);
renderer.setSize(box.clientWidth, box.clientHeight);
box.appendChild(renderer.domElement);
var scene = new THREE.Scene();
scene.background = new THREE.Color(0xffffff);
scene.add(new THREE.AmbientLight(0xffffff, 0.45));
var light = new THREE.DirectionalLight(0xffffff, 0.8);
scene.add(light);
var camera = new THREE.PerspectiveCamera(35, box.clientWidth / box.clientHeight, 0.1, 10000);
camera.up.set(0, 0, 1);
var controls = new THREE.TrackballControls(camera, renderer.domElement);
controls.rotateSpeed = 2.0; controls.zoomSpeed = 1.2; controls.panSpeed = 0.8; controls.staticMoving = true;
var fingers = {}, parts = [], patches = [], jaw = 'closed-0';
function render(){ light.position.copy(camera.position); renderer.render(scene, camera); }
controls.addEventListener('change', render);
function mat(color, opts){
  var o = {color: new THREE.Color(color), side: THREE.DoubleSide, shininess: 30, flatShading: true};
  for (var k in (opts || {})) o[k] = opts[k];
  return new THREE.MeshPhongMaterial(o);
}
function place(){
  var open = jaw === 'open', k = open ? -1 : parseInt(jaw.split('-')[1], 10);
  for (var j in fingers){
    var dx = open ? meta.open_dx_mm[j] : ((meta.parts[k] || {}).closed_dx_mm || {})[j] || 0;
    fingers[j].position.x = dx;
    patches.forEach(function(p){ if (p.jaw === j) p.obj.position.x = dx; });
  }
  render();
}
function setPart(i, on){
  if (parts[i]) parts[i].visible = on;
  patches.forEach(function(p){ if (p.part === i) p.obj.visible = on; });
  render();
}
function buildControls(){
  var c = document.getElementById('controls');
  var h = '<b>Parts</b>';
  meta.parts.forEach(function(p, i){
    h += '<label><input type="checkbox" id="part-' + i + '" checked> <span class="sw" style="background:' + p.color + '"></span>' +
         p.name.replace(/[&<>"]/g, function(s){ return {'&':'&amp;','<':'&lt;','>':'&gt;','"':'&quot;'}[s]; }) + '</label>';
  });
  h += '<b>Jaws</b><label><input type="radio" name="jaw" id="jaw-open"> open</label>';
  meta.parts.forEach(function(p, i){
    h += '<label><input type="radio" name="jaw" id="jaw-closed-' + i + '"' + (i === 0 ? ' checked' : '') + '> closed on ' +
         p.name.replace(/[&<>"]/g, '') + '</label>';
  });
  h += '<p style="font-size:12px;color:#555">drag: turn, wheel: zoom, right-drag: pan; mm, gripper frame (z up)</p>';
  c.innerHTML = h;
  meta.parts.forEach(function(p, i){
    document.getElementById('part-' + i).addEventListener('change', function(e){ setPart(i, e.target.checked); });
    document.getElementById('jaw-closed-' + i).addEventListener('change', function(){ jaw = 'closed-' + i; place(); });
  });
  document.getElementById('jaw-open').addEventListener('change', function(){ jaw = 'open'; place(); });
}
function fit(){
  var bb = new THREE.Box3().setFromObject(scene), s = new THREE.Sphere();
  bb.getBoundingSphere(s);
  var d = s.radius / Math.sin(camera.fov * Math.PI / 360) * 0.8;
  camera.position.set(s.center.x + 0.55 * d, s.center.y - 0.7 * d, s.center.z + 0.45 * d);
  camera.near = d / 100; camera.far = d * 10; camera.updateProjectionMatrix();
  controls.target.copy(s.center); controls.update();
}
function clickFromHash(){
  var m = /click=([^&]*)/.exec(window.location.hash || '');
  if (!m) return;
  m[1].split(',').forEach(function(id){ var el = document.getElementById(id); if (el) el.click(); });
}
var loader = new THREE.GLTFLoader();
loader.parse(Uint8Array.from(atob(b64), function(c){ return c.charCodeAt(0); }).buffer, '', function(gltf){
  var root = gltf.scene;
  root.traverse(function(o){
    if (!o.isMesh) return;
    var n = o.name, m;
    if ((m = /^finger_(left|right)$/.exec(n))) { o.material = mat(meta.fingers[m[1]]); fingers[m[1]] = o; }
    else if ((m = /^part_(\d+)$/.exec(n))) { o.material = mat(meta.parts[+m[1]].color, {transparent: true, opacity: 0.85}); parts[+m[1]] = o; }
    else if ((m = /^patch_(\d+)_(left|right)$/.exec(n))) {
      o.material = mat(meta.parts[+m[1]].color, {emissive: new THREE.Color(meta.parts[+m[1]].color), emissiveIntensity: 0.6,
                                                  polygonOffset: true, polygonOffsetFactor: -2});
      patches.push({obj: o, part: +m[1], jaw: m[2]});
    }
  });
  scene.add(root);
  buildControls();
  fit();
  place();
  clickFromHash();
  render();
  document.body.dataset.gafdReady = '1';
}, function(err){ console.error('report.html: the 3D scene could not be read: ' + err); });
function animate(){ requestAnimationFrame(animate); controls.update(); }
animate();
window.addEventListener('resize', function(){ controls.handleResize(); render(); });
})();
"""


def _picture(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<figure><img alt="{_e(caption)}" src="data:image/png;base64,{data}"><figcaption>{_e(caption)}</figcaption></figure>'


def write_report_html(path: Path | str, report: Mapping, *, glb: bytes | None, meta: Mapping | None,
                      pictures: Sequence[Path | str] = (), js: str | None = None) -> Path:
    """Write ``report.html`` (atomically).

    Args:
        path: the page to write.
        report: the ``report.json`` content.
        glb, meta: the 3D scene and its description (:func:`viewer_scene`); None: no 3D view.
        pictures: PNG files to embed, in order (a missing file is left out).
        js: the viewer script (default :func:`viewer_js`).

    Returns:
        ``path``.
    """
    path = Path(path)
    meta = dict(meta or {})
    colors = {p["name"]: p["color"] for p in meta.get("parts", [])}
    title = f"GAFD design: {report.get('name', '')}"
    verdict = ("<p><b>Feasible</b>: both fingers are watertight and every part is held without unwanted collision.</p>"
               if report.get("feasible") else
               "<p class=\"bad\">Not feasible: " + "; ".join(_e(r) for r in report.get("reasons", []) or []) + "</p>")
    pics = "".join(_picture(Path(p), Path(p).stem) for p in pictures if Path(p).is_file())
    if glb is not None:
        meta_json = json.dumps(meta).replace("</", "<\\/")
        view = (f'<div id="view"><div id="canvas-box"></div><div id="controls"></div></div>'
                f'<script type="application/json" id="gafd-meta">{meta_json}</script>'
                f'<script type="application/octet-stream" id="gafd-glb">{base64.b64encode(glb).decode("ascii")}</script>'
                f'<script>{js if js is not None else viewer_js()}</script><script>{_APP}</script>')
    else:
        view = "<p>No 3D view: the design has no fingers.</p>"
    body = (f'<h1>{_e(title)}</h1>'
            + (f"<p>{_e(report.get('description'))}</p>" if report.get("description") else "")
            + f"<p>Gripper <b>{_e(report.get('gripper'))}</b>, finger material <b>{_e(report.get('finger_material'))}</b>.</p>"
            + verdict + view + "<h2>Parts</h2>" + _parts_table(report, colors)
            + "<h2>Fingers</h2>" + _fingers_table(report) + _print_table(report)
            + ("<h2>Pictures</h2>" + pics if pics else ""))
    page = (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>{_e(title)}</title>'
            f'<style>{_CSS}</style></head><body>{body}</body></html>\n')
    write_bytes_atomic(path, page.encode("utf-8"))
    return path
