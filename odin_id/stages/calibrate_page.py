"""The point-picking page of ``odin calibrate RUN``: a local web server and its one page.

The standard calls::

    page = CalibrationPage("RUN", lanes=8)       # background image, candidates, template (no server yet)
    server = make_server(page)                  # ThreadingHTTPServer on 127.0.0.1, a free port
    print(server.url)                           # http://127.0.0.1:PORT/?token=...
    server.serve_forever()                      # until POST /api/quit (the page's Quit button)

The server listens on 127.0.0.1 only and answers only requests that carry its random token
(``secrets.token_urlsafe``) in the query string (``?token=...``); every other request gets 403. The page
(HTML, CSS and JavaScript in :data:`PAGE_HTML`, no external resources) shows the run's background image
(PNG, served from memory); the work is done here, behind a small JSON API:

=======================  ===============================================================================
GET  /                   the page
GET  /background.png     the pool without the vehicle (:func:`odin_id.stages.calibrate.background_image`)
GET  /api/state          image size, pool, candidates, the template, the run's points so far
POST /api/template       ``{lanes, edge_offset_m}`` -> the pool template's named points
POST /api/snap           ``{u, v, radius_px}`` -> the snapped pixel and its offset
POST /api/evaluate       ``{points: [{u, v, x, y}, ...]}`` -> the residual table (px, cm, leave-one-out cm)
POST /api/save           the same points -> experiment.toml (:func:`odin_id.stages.calibrate.save_camera_points`)
POST /api/quit           stops the server
=======================  ===============================================================================

Errors are ``400 {"error": "..."}`` with the one-line message of the ValueError.
"""

from __future__ import annotations

import json
import math
import secrets
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit

import numpy as np

from odin_id.stages.calibrate import (
    background_image,
    evaluate_points,
    read_calibration_run,
    save_camera_points,
)
from odin_id.video.markings import marking_candidates, pool_template, snap_to_candidate

__all__ = ["PAGE_HTML", "CalibrationPage", "make_server"]

DEFAULT_LANES = 8


class CalibrationPage:
    """What the page shows and does for one run (everything but the HTTP).

    Parameters
    ----------
    run_dir : str or Path
    lanes : int, default 8
        Lane count of the template at first (the page can change it).
    edge_offset_m : float, default 0
        The template's markings lie this far outside the water's edge [m] (the page can change it).
    samples : int, default 31
        Frames the background image is the median of.
    """

    def __init__(self, run_dir, lanes=DEFAULT_LANES, edge_offset_m=0.0, samples=31):
        import cv2

        self.run = read_calibration_run(run_dir)
        pool_template(self.run.pool.length_m, self.run.pool.width_m, lanes, edge_offset_m)  # validates
        self.lanes, self.edge_offset_m = int(lanes), float(edge_offset_m)
        self.image = background_image(self.run.video_path, samples)
        ok, png = cv2.imencode(".png", self.image)
        if not ok:
            raise RuntimeError("could not encode the background image as PNG")
        self.png = png.tobytes()
        self.candidates = marking_candidates(self.image)
        h, w = self.image.shape[:2]
        self.snap_radius_px = max(4.0, 8.0 * w / 1280.0)
        self.token = secrets.token_urlsafe(24)
        self.saved = []  # (experiment path, backup path) of each save

    def state(self):
        """GET /api/state."""
        h, w = self.image.shape[:2]
        r = self.run
        return {
            "run": str(r.run_dir),
            "experiment": str(r.experiment_path),
            "width": w,
            "height": h,
            "pool": {"length_m": r.pool.length_m, "width_m": r.pool.width_m},
            "intrinsics": r.matrix is not None,
            "lanes": self.lanes,
            "edge_offset_m": self.edge_offset_m,
            "snap_radius_px": self.snap_radius_px,
            "candidates": [
                {"u": float(u), "v": float(v), "kind": k}
                for (u, v), k in zip(self.candidates.pixels, self.candidates.kinds)
            ],
            "template": self.template({"lanes": self.lanes, "edge_offset_m": self.edge_offset_m})["template"],
            "points": [
                {"u": float(u), "v": float(v), "x": float(x), "y": float(y)}
                for (u, v), (x, y) in zip(r.points_pixel, r.points_pool)
            ],
        }

    def template(self, body):
        """POST /api/template: ``{lanes, edge_offset_m}``."""
        lanes = _number(body, "lanes")
        off = _number(body, "edge_offset_m", default=0.0)
        pts = pool_template(self.run.pool.length_m, self.run.pool.width_m, lanes, off)
        return {"template": [{"name": p.name, "x": p.x_m, "y": p.y_m} for p in pts]}

    def snap(self, body):
        """POST /api/snap: ``{u, v, radius_px}``."""
        u, v = _number(body, "u"), _number(body, "v")
        radius = _number(body, "radius_px", default=self.snap_radius_px)
        s = snap_to_candidate((u, v), self.candidates, radius)
        return {
            "u": float(s.pixel[0]),
            "v": float(s.pixel[1]),
            "du": float(s.offset_px[0]),
            "dv": float(s.offset_px[1]),
            "kind": s.kind,
            "snapped": s.snapped,
        }

    def evaluate(self, body):
        """POST /api/evaluate: ``{points: [{u, v, x, y}, ...]}`` -> the residual table."""
        px, pool = _points(body)
        return evaluate_points(px, pool, self.run.matrix, self.run.distortion).to_dict()

    def save(self, body):
        """POST /api/save: the points -> experiment.toml (after the backup)."""
        px, pool = _points(body)
        path, backup = save_camera_points(self.run.run_dir, px, pool)
        self.saved.append((path, backup))
        table = evaluate_points(px, pool, self.run.matrix, self.run.distortion)
        return {"saved": str(path), "backup": str(backup), "residuals": table.to_dict()}


def _number(body, key, default=None):
    v = body.get(key, default) if isinstance(body, dict) else None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"request: `{key}` must be a finite number, got {v!r}")
    return v


def _points(body):
    pts = body.get("points") if isinstance(body, dict) else None
    if not isinstance(pts, list):
        raise ValueError("request: `points` must be a list of {u, v, x, y}")
    out = []
    for i, p in enumerate(pts):
        if not isinstance(p, dict):
            raise ValueError(f"request: point {i + 1} must be an object {{u, v, x, y}}")
        try:
            out.append([_number(p, k) for k in ("u", "v", "x", "y")])
        except ValueError as exc:
            raise ValueError(f"point {i + 1}: {str(exc).removeprefix('request: ')}") from None
    a = np.array(out, float).reshape(-1, 4)
    return a[:, :2], a[:, 2:]


class _Handler(BaseHTTPRequestHandler):
    """Serves one :class:`CalibrationPage` (``self.server.page``)."""

    server_version = "odin-calibrate"

    def log_message(self, format, *args):  # no access log on the terminal
        pass

    def _authorised(self):
        q = parse_qs(urlsplit(self.path).query)
        token = (q.get("token") or [""])[0]
        if not secrets.compare_digest(token.encode(), self.server.page.token.encode()):
            self._send(
                403, b"403 forbidden: this page needs the token of its URL\n", "text/plain; charset=utf-8"
            )
            return False
        return True

    def _send(self, status, data, ctype):
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(data)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(data)

    def _json(self, status, doc):
        self._send(status, json.dumps(doc, allow_nan=False).encode(), "application/json")

    def do_GET(self):
        if not self._authorised():
            return
        page = self.server.page
        route = urlsplit(self.path).path
        if route == "/":
            self._send(200, PAGE_HTML.encode(), "text/html; charset=utf-8")
        elif route == "/background.png":
            self._send(200, page.png, "image/png")
        elif route == "/api/state":
            self._json(200, page.state())
        else:
            self._send(404, b"404 not found\n", "text/plain; charset=utf-8")

    def do_POST(self):
        if not self._authorised():
            return
        page = self.server.page
        route = urlsplit(self.path).path
        actions = {
            "/api/template": page.template,
            "/api/snap": page.snap,
            "/api/evaluate": page.evaluate,
            "/api/save": page.save,
        }
        if route == "/api/quit":
            self._json(200, {"quit": True})
            threading.Thread(target=self.server.shutdown, daemon=True).start()
            return
        if route not in actions:
            self._send(404, b"404 not found\n", "text/plain; charset=utf-8")
            return
        try:
            n = int(self.headers.get("Content-Length") or 0)
            body = json.loads(self.rfile.read(n) or b"{}") if n <= 1_000_000 else None
            if body is None:
                raise ValueError("request: body too large")
            self._json(200, actions[route](body))
        except json.JSONDecodeError as exc:
            self._json(400, {"error": f"request: not JSON: {exc}"})
        except (ValueError, RuntimeError, OSError) as exc:
            self._json(400, {"error": " ".join(str(exc).split())})


def make_server(page, port=0, host="127.0.0.1"):
    """A ThreadingHTTPServer for `page` on `host` (127.0.0.1: this machine only), port `port` (0: a free one).

    The server's ``url`` attribute is the page's address with its token; ``serve_forever()`` runs it until
    ``shutdown()`` (the page's Quit button).
    """
    server = ThreadingHTTPServer((host, int(port)), _Handler)
    server.daemon_threads = True
    server.page = page
    server.url = f"http://{host}:{server.server_address[1]}/?token={page.token}"
    return server


PAGE_HTML = r"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>odin calibrate</title>
<style>
body{font:14px system-ui,sans-serif;margin:0;display:flex;height:100vh}
#view{flex:1;overflow:auto;background:#333}
#img{display:block;cursor:crosshair;image-rendering:pixelated}
#side{width:720px;overflow:auto;padding:8px;box-sizing:border-box}
h1{font-size:16px;margin:0 0 6px}
label{margin-right:10px;white-space:nowrap}
input[type=number]{width:70px}
table{border-collapse:collapse;margin:8px 0;width:100%}
td,th{border-bottom:1px solid #ddd;padding:2px 3px;text-align:right;font-variant-numeric:tabular-nums}
td.name select{width:140px}
td input{width:60px}
tr.sel{background:#ffd}
tr.out td{color:#b00}
#status{margin-top:6px;white-space:pre-wrap}
.err{color:#b00}
.help{color:#555;font-size:12px}
</style></head>
<body>
<div id="view"><canvas id="img"></canvas></div>
<div id="side">
<h1>odin calibrate <span id="run"></span></h1>
<div class="help">Click a marking on the water surface; the click snaps to the nearest candidate
(cyan) within the snap radius. Give its pool coordinates: pick it from the template or type x, y [m].
Click a row's number, then the image, to move that point.</div>
<p>
<label>lanes <input id="lanes" type="number" min="1" step="1"></label>
<label>edge offset [m] <input id="offset" type="number" step="0.005"></label>
<label>snap radius [px] <input id="radius" type="number" min="0" step="0.5"></label><br>
<label>zoom <select id="zoom"><option>1</option><option selected>2</option><option>3</option><option>4</option></select></label>
<label><input id="showcand" type="checkbox" checked> candidates</label>
<button id="clear">Clear all</button>
</p>
<table id="points"><thead><tr><th>#</th><th>u px</th><th>v px</th><th>snap</th><th>template</th>
<th>x m</th><th>y m</th><th>res px</th><th>res cm</th><th>LOO cm</th><th></th></tr></thead><tbody></tbody></table>
<div id="summary"></div>
<p><button id="save">Save to experiment.toml</button> <button id="quit">Quit</button></p>
<div id="status"></div>
</div>
<script>
"use strict";
const token = new URLSearchParams(location.search).get("token");
const $ = (id) => document.getElementById(id);
const canvas = $("img"), ctx = canvas.getContext("2d"), img = new Image();
let S = null, points = [], res = null, sel = -1, template = [];

async function api(path, body) {
  const r = await fetch(path + "?token=" + encodeURIComponent(token),
    body === undefined ? {} : {method: "POST", headers: {"Content-Type": "application/json"}, body: JSON.stringify(body)});
  const d = await r.json();
  if (!r.ok) throw new Error(d.error || r.statusText);
  return d;
}
function status(msg, err) { $("status").textContent = msg; $("status").className = err ? "err" : ""; }
function f(v, d) { return v === null || v === undefined || !isFinite(v) ? "\u2013" : Number(v).toFixed(d); }

function draw() {
  ctx.drawImage(img, 0, 0);
  if ($("showcand").checked) {
    ctx.strokeStyle = "#0ff"; ctx.lineWidth = 0.5;
    for (const c of S.candidates) { ctx.beginPath(); ctx.arc(c.u + 0.5, c.v + 0.5, 1.5, 0, 7); ctx.stroke(); }
  }
  points.forEach((p, i) => {
    const x = p.u + 0.5, y = p.v + 0.5;
    ctx.strokeStyle = i === sel ? "#ff0" : "#f22"; ctx.lineWidth = 0.7;
    ctx.beginPath(); ctx.moveTo(x - 4, y); ctx.lineTo(x + 4, y); ctx.moveTo(x, y - 4); ctx.lineTo(x, y + 4); ctx.stroke();
    if (p.du || p.dv) { ctx.strokeStyle = "#ff0"; ctx.beginPath(); ctx.moveTo(x - p.du, y - p.dv); ctx.lineTo(x, y); ctx.stroke(); }
    ctx.fillStyle = "#f22"; ctx.font = "7px sans-serif"; ctx.fillText(String(i + 1), x + 3, y - 3);
  });
}
function zoom() { const z = Number($("zoom").value); canvas.style.width = S.width * z + "px"; canvas.style.height = S.height * z + "px"; }

function options(p) {
  let o = '<option value="">\u2014</option>';
  template.forEach((t, k) => { o += `<option value="${k}"${p.t === k ? " selected" : ""}>${t.name}</option>`; });
  return o;
}
function table() {
  const tb = $("points").tBodies[0]; tb.innerHTML = "";
  points.forEach((p, i) => {
    const tr = tb.insertRow();
    tr.dataset.i = i;
    const snap = p.kind ? `${f(p.du, 1)}, ${f(p.dv, 1)} ${p.kind}` : "\u2013";
    tr.innerHTML = `<td class="num"><a href="#">${i + 1}</a></td><td>${f(p.u, 2)}</td><td>${f(p.v, 2)}</td><td>${snap}</td>` +
      `<td class="name"><select class="tpl">${options(p)}</select></td>` +
      `<td><input class="x" type="number" step="0.001" value="${p.x ?? ""}"></td>` +
      `<td><input class="y" type="number" step="0.001" value="${p.y ?? ""}"></td>` +
      `<td class="rpx"></td><td class="rcm"></td><td class="loo"></td>` +
      `<td><button class="del" title="delete">\u00d7</button></td>`;
  });
  showResiduals();
}
function showResiduals() {
  for (const tr of $("points").tBodies[0].rows) {
    const i = Number(tr.dataset.i), r = res && res.rows[i];
    tr.querySelector(".rpx").textContent = f(r && r.residual_px, 2);
    tr.querySelector(".rcm").textContent = f(r && r.residual_cm, 1);
    tr.querySelector(".loo").textContent = f(r && r.loo_cm, 1);
    tr.className = (i === sel ? "sel" : "") + (r && r.inlier === false ? " out" : "");
  }
  const s = res && res.summary;
  $("summary").textContent = !s ? "" : s.fitted
    ? `${s.inliers}/${s.n} inliers: RMSE ${f(s.rmse_px, 2)} px, ${f(s.rmse_cm, 1)} cm; leave-one-out RMSE ${f(s.loo_rmse_cm, 1)} cm`
    : `no fit yet: ${s.message}`;
  draw();
}
let seq = 0;
async function evaluate() {
  const mine = ++seq;
  const use = points.map((p, i) => [p, i]).filter(([p]) => isFinite(p.x) && isFinite(p.y) && p.x !== null && p.y !== null);
  const rows = points.map(() => null);
  try {
    const d = await api("/api/evaluate", {points: use.map(([p]) => ({u: p.u, v: p.v, x: p.x, y: p.y}))});
    if (mine !== seq) return;  // a later evaluation is on its way
    use.forEach(([, i], k) => { rows[i] = d.points[k]; });
    res = {rows, summary: {fitted: d.fitted, message: d.message, n: use.length,
      inliers: d.points.filter((r) => r.inlier).length, rmse_px: d.rmse_px, rmse_cm: d.rmse_cm, loo_rmse_cm: d.loo_rmse_cm}};
  } catch (e) { if (mine !== seq) return; res = {rows, summary: null}; status(e.message, true); }
  showResiduals();
  document.body.dataset.evaluated = String(mine);
}

canvas.addEventListener("click", async (e) => {
  const b = canvas.getBoundingClientRect();
  // pixel centres are at integer (u, v): the canvas pixel u covers [u, u + 1) of the image
  const u = (e.clientX - b.left) * S.width / b.width - 0.5, v = (e.clientY - b.top) * S.height / b.height - 0.5;
  try {
    const s = await api("/api/snap", {u, v, radius_px: Number($("radius").value) || 0});
    const p = {u: s.u, v: s.v, du: s.du, dv: s.dv, kind: s.kind, x: null, y: null, t: null};
    if (sel >= 0) { Object.assign(points[sel], {u: p.u, v: p.v, du: p.du, dv: p.dv, kind: p.kind}); sel = -1; }
    else points.push(p);
    table();
    status(s.snapped ? `snapped to a ${s.kind} ${Math.hypot(s.du, s.dv).toFixed(2)} px away` : "not snapped (no candidate within the radius)");
    evaluate();
  } catch (err) { status(err.message, true); }
});
$("points").addEventListener("click", (e) => {
  const tr = e.target.closest("tr"); if (!tr || tr.dataset.i === undefined) return;
  const i = Number(tr.dataset.i);
  if (e.target.closest(".del")) { points.splice(i, 1); sel = -1; table(); evaluate(); }
  else if (e.target.closest(".num")) { e.preventDefault(); sel = sel === i ? -1 : i; table(); }
});
$("points").addEventListener("change", (e) => {
  const tr = e.target.closest("tr"), p = points[Number(tr.dataset.i)];
  if (e.target.classList.contains("tpl")) {
    const k = e.target.value === "" ? null : Number(e.target.value);
    p.t = k;
    if (k !== null) { p.x = template[k].x; p.y = template[k].y; tr.querySelector(".x").value = p.x; tr.querySelector(".y").value = p.y; }
  } else {
    const v = e.target.value === "" ? null : Number(e.target.value);
    if (e.target.classList.contains("x")) p.x = v; else p.y = v;
    p.t = null; tr.querySelector(".tpl").value = "";
  }
  evaluate();
});
async function loadTemplate() {
  try {
    const d = await api("/api/template", {lanes: Number($("lanes").value), edge_offset_m: Number($("offset").value) || 0});
    template = d.template; points.forEach((p) => { p.t = null; }); table();
  } catch (e) { status(e.message, true); }
}
$("lanes").addEventListener("change", loadTemplate);
$("offset").addEventListener("change", loadTemplate);
$("zoom").addEventListener("change", zoom);
$("showcand").addEventListener("change", draw);
$("clear").addEventListener("click", () => { points = []; sel = -1; table(); evaluate(); });
$("save").addEventListener("click", async () => {
  if (points.some((p) => p.x === null || p.y === null || !isFinite(p.x) || !isFinite(p.y)))
    return status("every point needs its pool x and y before saving", true);
  try {
    const d = await api("/api/save", {points: points.map((p) => ({u: p.u, v: p.v, x: p.x, y: p.y}))});
    status(`saved ${d.saved} (the old file is in ${d.backup})`);
  } catch (e) { status(e.message, true); }
});
$("quit").addEventListener("click", async () => { await api("/api/quit", {}); status("the server has stopped; close this tab"); });

(async () => {
  S = await api("/api/state");
  $("run").textContent = S.run;
  $("lanes").value = S.lanes; $("offset").value = S.edge_offset_m; $("radius").value = S.snap_radius_px;
  template = S.template;
  points = S.points.map((p) => ({u: p.u, v: p.v, du: 0, dv: 0, kind: null, x: p.x, y: p.y, t: null}));
  canvas.width = S.width; canvas.height = S.height; zoom();
  img.onload = () => { table(); evaluate(); document.body.dataset.ready = "1"; };
  img.src = "/background.png?token=" + encodeURIComponent(token);
})();
</script>
</body></html>
"""
