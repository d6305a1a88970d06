// panicle-bench report: offline 3D point-cloud viewer (no WebGL, no network; see reports/viewer.py).
// panicleViewer(container, data) builds the controls and a canvas in `container` and draws `data`:
// {lo, step, clouds: [{name, n, n_all, xyz (base64 uint16 LE, n x 3), rgb (base64 uint8, n x 3)}],
//  sites: {n, xyz} | null, title}. Points are in the panicle's frame (x right, y up, z toward the
// first camera, metres); drag to orbit, wheel to zoom, shift+drag to pan.
function panicleViewer(root, data) {
  "use strict";
  var W = 720, H = 540, BG = [255, 255, 255];
  var PALETTE = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
                 [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]];

  function bytes(b64) {
    var s = atob(b64), a = new Uint8Array(s.length);
    for (var i = 0; i < s.length; i++) a[i] = s.charCodeAt(i);
    return a;
  }
  function points(b64) {
    var b = bytes(b64), n = b.length / 6, out = new Float32Array(n * 3);
    var dv = new DataView(b.buffer);
    for (var i = 0; i < n * 3; i++) out[i] = data.lo[i % 3] + data.step[i % 3] * dv.getUint16(2 * i, true);
    return out;
  }

  var clouds = data.clouds.map(function (c, k) {
    return { name: c.name, n: c.n, nAll: c.n_all, xyz: points(c.xyz), rgb: bytes(c.rgb),
             colour: PALETTE[k % PALETTE.length], on: k === 0 };
  });
  var sites = data.sites ? points(data.sites.xyz) : null;
  var state = { yaw: 0, pitch: 0.15, dist: 0, panX: 0, panY: 0, byVariant: false, sites: false, size: 2 };

  // the scene's radius from the first cloud: the start distance frames it
  var radius = 0;
  (function () {
    var p = clouds.length ? clouds[0].xyz : new Float32Array(3);
    for (var i = 0; i < p.length; i += 3) radius = Math.max(radius, Math.hypot(p[i], p[i + 1], p[i + 2]));
    radius = radius || 0.05;
  })();
  var FOCAL = H / (2 * Math.tan(0.35));
  state.dist = radius / Math.tan(0.3);

  // ---- the page elements
  if (data.title) {
    var t = document.createElement("p");
    t.textContent = data.title;
    root.appendChild(t);
  }
  var bar = document.createElement("div");
  bar.className = "viewer-controls";
  root.appendChild(bar);
  function checkbox(label, checked, onchange, name) {
    var l = document.createElement("label"), c = document.createElement("input");
    c.type = "checkbox";
    c.checked = checked;
    if (name) c.name = name;
    c.addEventListener("change", function () { onchange(c.checked); draw(); });
    l.appendChild(c);
    l.appendChild(document.createTextNode(" " + label + " "));
    bar.appendChild(l);
    return c;
  }
  clouds.forEach(function (c) {
    checkbox(c.name + " (" + c.n.toLocaleString("en") + (c.n < c.nAll ? " of " + c.nAll.toLocaleString("en") : "") + ")",
             c.on, function (v) { c.on = v; }, "cloud");
  });
  if (sites) checkbox("counted seed sites (" + data.sites.n + ")", false, function (v) { state.sites = v; }, "sites");
  checkbox("colour by variant", false, function (v) { state.byVariant = v; }, "colour");
  var reset = document.createElement("button");
  reset.type = "button";
  reset.textContent = "reset view";
  reset.addEventListener("click", function () {
    state.yaw = 0; state.pitch = 0.15; state.dist = radius / Math.tan(0.3); state.panX = state.panY = 0; draw();
  });
  bar.appendChild(reset);

  var canvas = document.createElement("canvas");
  canvas.width = W;
  canvas.height = H;
  canvas.style.maxWidth = "100%";
  canvas.style.border = "1px solid #ddd";
  canvas.style.cursor = "grab";
  canvas.setAttribute("aria-label", "interactive 3D view of the fused point cloud");
  root.appendChild(canvas);
  var ctx = canvas.getContext("2d");
  var image = ctx.createImageData(W, H);
  var zbuf = new Float32Array(W * H);

  // ---- drawing: perspective projection, square splats, nearest point wins
  function draw() {
    var px = image.data, i, k;
    for (i = 0; i < W * H; i++) {
      zbuf[i] = Infinity;
      px[4 * i] = BG[0]; px[4 * i + 1] = BG[1]; px[4 * i + 2] = BG[2]; px[4 * i + 3] = 255;
    }
    var cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
    var drawn = 0;
    function splat(x, y, z, r, g, b, size, depthTest) {
      // camera looks along -z of the rotated frame from distance dist
      var xr = cy * x + sy * z, zr = -sy * x + cy * z;
      var yr = cp * y - sp * zr, zc = sp * y + cp * zr;
      var depth = state.dist - zc;
      if (depth <= 1e-6) return;
      var u = Math.round(W / 2 + FOCAL * (xr + state.panX) / depth);
      var v = Math.round(H / 2 - FOCAL * (yr + state.panY) / depth);
      var h = size >> 1;
      for (var dv = -h; dv < size - h; dv++) {
        var row = v + dv;
        if (row < 0 || row >= H) continue;
        for (var du = -h; du < size - h; du++) {
          var col = u + du;
          if (col < 0 || col >= W) continue;
          var j = row * W + col;
          if (depthTest && depth >= zbuf[j]) continue;
          zbuf[j] = depthTest ? depth : -Infinity;
          px[4 * j] = r; px[4 * j + 1] = g; px[4 * j + 2] = b;
          drawn++;
        }
      }
    }
    clouds.forEach(function (c) {
      if (!c.on) return;
      for (k = 0; k < c.n; k++) {
        var r = state.byVariant ? c.colour[0] : c.rgb[3 * k];
        var g = state.byVariant ? c.colour[1] : c.rgb[3 * k + 1];
        var b = state.byVariant ? c.colour[2] : c.rgb[3 * k + 2];
        splat(c.xyz[3 * k], c.xyz[3 * k + 1], c.xyz[3 * k + 2], r, g, b, state.size, true);
      }
    });
    if (state.sites && sites) {
      for (k = 0; k < sites.length; k += 3) splat(sites[k], sites[k + 1], sites[k + 2], 214, 39, 40, 4, false);
    }
    ctx.putImageData(image, 0, 0);
    canvas.dataset.drawn = String(drawn);
  }

  // ---- interaction
  var drag = null;
  canvas.addEventListener("mousedown", function (e) { drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey }; });
  window.addEventListener("mouseup", function () { drag = null; });
  window.addEventListener("mousemove", function (e) {
    if (!drag) return;
    var dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) {
      state.panX += dx * state.dist / FOCAL; state.panY -= dy * state.dist / FOCAL;
    } else {
      state.yaw += dx * 0.01;
      state.pitch = Math.max(-1.5, Math.min(1.5, state.pitch + dy * 0.01));
    }
    draw();
  });
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault();
    state.dist = Math.max(radius * 0.2, state.dist * Math.exp(e.deltaY * 0.001));
    draw();
  }, { passive: false });
  draw();
  return { draw: draw, state: state, clouds: clouds, canvas: canvas };
}
