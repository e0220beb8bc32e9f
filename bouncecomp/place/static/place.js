// bouncecomp place: point at the photo, see the throw. Talks only to the server that served it
// (/scene, /photo, /trajectory, /render), with the token from this page's URL on every request.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
const $ = (id) => document.getElementById(id);
const LAYERS = ["balls-layer", "preview-layer", "path-layer", "marks-layer"];
const PATH_COLOR = "#ffd400";

// Everything the page knows; tests read it too.
const place = window.place = {
  scene: null,       // GET /scene
  throw: null,       // the throw being edited: the body of /trajectory and /render
  last: null,        // the last /trajectory reply drawn as the path (the chosen --resim mode)
  preview: null,     // the last --resim off reply (drawn dashed while a slower mode runs)
  error: null,
  version: 0, previewVersion: -1, pathVersion: -1, busy: false, dragging: false,
  idle: () => !place.busy && place.previewVersion === place.version && place.pathVersion === place.version,
};

async function api(path, body) {
  const init = body === undefined ? {} : {
    method: "POST", headers: {"Content-Type": "application/json"}, body: JSON.stringify(body)};
  const r = await fetch(`${path}?token=${encodeURIComponent(TOKEN)}`, init);
  const data = await r.json();
  if (!r.ok) {
    const e = new Error(data.error || r.statusText);
    e.status = r.status;
    throw e;
  }
  return data;
}

function throwBody() {
  const t = place.throw;
  return {start: t.start, start_depth: t.start_depth, aim: t.aim, speed: t.speed, spin: t.spin,
          ball: t.ball || null, resim: t.resim};
}

// ---------------------------------------------------------------------------------------------
// Asking for trajectories: one request at a time, always for the latest throw. The plain
// simulation (--resim off) comes first and fast; a slower mode follows once the drag ends.
// ---------------------------------------------------------------------------------------------
function changed() {
  place.version += 1;
  showThrow();
  pump();
}

async function pump() {
  if (place.busy || !place.scene) return;
  place.busy = true;
  try {
    for (;;) {
      const v = place.version, body = throwBody();
      if (place.previewVersion !== v) {
        await fetchTrajectory({...body, resim: "off"}, v, body.resim === "off" ? "path" : "preview");
        place.previewVersion = v;
        if (body.resim === "off") place.pathVersion = v;
        continue;
      }
      if (place.pathVersion !== v && !place.dragging) {
        await fetchTrajectory(body, v, "path");
        place.pathVersion = v;
        continue;
      }
      break;
    }
  } finally {
    place.busy = false;
  }
}

async function fetchTrajectory(body, v, target) {
  if (target === "path" && body.resim !== "off") $("status").textContent = `re-simulating (${body.resim})…`;
  let r;
  try {
    r = await api("trajectory", body);
  } catch (e) {
    if (place.version === v) showError(e.message);
    return;
  }
  if (place.version !== v) return;  // a newer throw is on its way
  showError(null);
  if (target === "path") {
    place.last = r;
    drawPath("path-layer", r, false);
    drawBalls(r);
    if (body.resim === "off") clear("preview-layer");
    $("command").value = r.command;
    showNotes(r);
    const n = r.bounces.length;
    $("status").textContent = `${body.resim}: ${r.ms} ms, ${n} bounce${n === 1 ? "" : "s"}` +
      (body.resim !== "off" && place.preview ? ` (plain simulation dashed)` : "");
  } else {
    place.preview = r;
    drawPath("preview-layer", r, true);
    clear("path-layer");
    clear("balls-layer");
    $("status").textContent = `off: ${r.ms} ms; ${body.resim} follows`;
  }
  drawMarks(r);
  if (place.throw.start_depth === null) setDepthSlider(r.start.depth);
}

// ---------------------------------------------------------------------------------------------
// Drawing. Every layer is a canvas the photo's size; photo pixel (u, v) is canvas (u + .5, v + .5).
// ---------------------------------------------------------------------------------------------
function clear(id) {
  const c = $(id), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  return g;
}

function drawPath(id, r, dashed) {
  const g = clear(id);
  g.lineCap = "round";
  g.lineJoin = "round";
  g.strokeStyle = dashed ? "#c8c8c8" : PATH_COLOR;
  if (dashed) g.setLineDash([6, 5]);
  for (let i = 1; i < r.path.length; i++) {
    const a = r.path[i - 1], b = r.path[i];
    if (!a || !b) continue;
    const seen = r.path_visible[i - 1] && r.path_visible[i];  // behind the scene: faint
    g.globalAlpha = seen ? 1 : 0.4;
    g.lineWidth = seen ? 2 : 1.5;
    g.beginPath();
    g.moveTo(a[0] + 0.5, a[1] + 0.5);
    g.lineTo(b[0] + 0.5, b[1] + 0.5);
    g.stroke();
  }
}

function drawBalls(r) {
  const g = clear("balls-layer");
  const rgb = [1, 3, 5].map((i) => parseInt(r.ball_color.slice(i, i + 2), 16));
  for (const b of r.balls) {
    if (!b.w || !b.h) continue;  // hidden behind the scene
    const bits = atob(b.mask), img = new ImageData(b.w, b.h);
    for (let i = 0; i < b.w * b.h; i++) {
      if (bits.charCodeAt(i >> 3) & (0x80 >> (i & 7))) img.data.set([rgb[0], rgb[1], rgb[2], 220], 4 * i);
    }
    const tile = document.createElement("canvas");
    tile.width = b.w;
    tile.height = b.h;
    tile.getContext("2d").putImageData(img, 0, 0);
    g.drawImage(tile, b.x0, b.y0);
  }
}

function drawMarks(r) {
  const g = clear("marks-layer"), s = place.scene;
  const scale = Math.max(1, s.width / 1280);
  g.lineWidth = 2 * scale;
  for (const b of r.bounces) {
    if (!b.uv) continue;
    g.strokeStyle = "#000";
    ring(g, b.uv, 7 * scale);
    g.strokeStyle = "#ff5050";
    ring(g, b.uv, 5 * scale);
  }
  const start = r.start.uv;
  if (!start) return;
  g.strokeStyle = "#fff";
  ring(g, start, 4 * scale);
  const aim = place.throw.aim || r.heading;
  if (aim) arrow(g, start, aim, 10 * scale);
  g.fillStyle = "#fff";
  g.font = `${12 * scale}px system-ui, sans-serif`;
  for (const b of r.balls) if (b.w) g.fillText(`${b.frame}`, b.u + b.radius_px + 3, b.v - b.radius_px);
}

function ring(g, p, radius) {
  g.beginPath();
  g.arc(p[0] + 0.5, p[1] + 0.5, radius, 0, 2 * Math.PI);
  g.stroke();
}

function arrow(g, a, b, head) {
  const ang = Math.atan2(b[1] - a[1], b[0] - a[0]);
  g.beginPath();
  g.moveTo(a[0] + 0.5, a[1] + 0.5);
  g.lineTo(b[0] + 0.5, b[1] + 0.5);
  for (const d of [-0.5, 0.5]) {
    g.moveTo(b[0] + 0.5, b[1] + 0.5);
    g.lineTo(b[0] + 0.5 - head * Math.cos(ang + d), b[1] + 0.5 - head * Math.sin(ang + d));
  }
  g.stroke();
}

// ---------------------------------------------------------------------------------------------
// The controls
// ---------------------------------------------------------------------------------------------
function showError(message) {
  place.error = message;
  $("error").textContent = message || "";
  $("error").classList.toggle("hidden", !message);
  if (message) {
    $("status").textContent = "";
    for (const id of ["path-layer", "preview-layer", "balls-layer"]) clear(id);
  }
}

function showNotes(r) {
  const ul = $("notes");
  ul.textContent = "";
  for (const note of r.notes) {
    const li = document.createElement("li");
    li.textContent = note;
    ul.appendChild(li);
  }
}

function showThrow() {
  const t = place.throw;
  $("start-text").textContent = t.start ? `${t.start[0]}, ${t.start[1]} px` : "default";
  $("aim-text").textContent = t.aim ? `${t.aim[0]}, ${t.aim[1]} px` : "default";
  $("start-depth-auto").checked = t.start_depth === null;
  if (t.start_depth !== null) setDepthSlider(t.start_depth);
  $("speed-num").value = t.speed;
  $("speed").value = t.speed;
  ["x", "y", "z"].forEach((axis, i) => {
    $(`spin-${axis}`).value = t.spin[i];
    $(`spin-${axis}-out`).textContent = t.spin[i];
  });
}

function setDepthSlider(z) {
  $("start-depth").value = z;
  $("start-depth-out").textContent = `${Number(z).toFixed(2)} m`;
}

function photoPixel(ev, inside) {
  const rect = $("marks-layer").getBoundingClientRect(), s = place.scene;
  let u = (ev.clientX - rect.left) * s.width / rect.width - 0.5;
  let v = (ev.clientY - rect.top) * s.height / rect.height - 0.5;
  if (inside) {  // a start must be on the photo; an aim may be off it
    u = Math.min(Math.max(u, 0), s.width - 1);
    v = Math.min(Math.max(v, 0), s.height - 1);
  }
  return [Math.round(u), Math.round(v)];
}

function wireControls() {
  const stage = $("stage");
  stage.addEventListener("mousedown", (ev) => {
    if (ev.button !== 0 || !place.scene) return;
    ev.preventDefault();
    const t = place.throw, p = photoPixel(ev, true);
    const old = t.start || (place.last && place.last.start.uv && place.last.start.uv.map(Math.round));
    if (t.aim && old) t.aim = [t.aim[0] + p[0] - old[0], t.aim[1] + p[1] - old[1]];  // the aim moves along
    t.start = p;
    place.dragging = true;
    place.down = [ev.clientX, ev.clientY];
    place.moved = false;
    changed();
  });
  window.addEventListener("mousemove", (ev) => {
    if (!place.dragging) return;
    if (!place.moved && Math.hypot(ev.clientX - place.down[0], ev.clientY - place.down[1]) < 4) return;
    place.moved = true;
    place.throw.aim = photoPixel(ev, false);
    changed();
  });
  window.addEventListener("mouseup", () => {
    if (!place.dragging) return;
    place.dragging = false;
    pump();  // the slower --resim mode waits for the drag to end
  });
  $("aim-reset").addEventListener("click", () => { place.throw.aim = null; changed(); });
  $("start-depth").addEventListener("input", (ev) => { place.throw.start_depth = Number(ev.target.value); changed(); });
  $("start-depth-auto").addEventListener("change", (ev) => {
    place.throw.start_depth = ev.target.checked ? null : Number($("start-depth").value);
    changed();
  });
  $("speed").addEventListener("input", (ev) => { place.throw.speed = Number(ev.target.value); changed(); });
  $("speed-num").addEventListener("change", (ev) => { place.throw.speed = Number(ev.target.value); changed(); });
  ["x", "y", "z"].forEach((axis, i) => $(`spin-${axis}`).addEventListener("input", (ev) => {
    place.throw.spin = place.throw.spin.slice();
    place.throw.spin[i] = Number(ev.target.value);
    changed();
  }));
  $("ball").addEventListener("change", (ev) => { place.throw.ball = ev.target.value; changed(); });
  $("resim").addEventListener("change", (ev) => { place.throw.resim = ev.target.value; changed(); });
  $("render").addEventListener("click", render);
  $("copy").addEventListener("click", copyCommand);
}

function fillSelect(id, values, selected, labels) {
  const sel = $(id);
  for (const v of values) {
    const o = document.createElement("option");
    o.value = v;
    o.textContent = (labels && labels[v]) || v;
    sel.appendChild(o);
  }
  sel.value = selected;
}

// ---------------------------------------------------------------------------------------------
// Render and the command line
// ---------------------------------------------------------------------------------------------
async function render() {
  const out = $("render-status");
  try {
    const state = await api("render", throwBody());
    $("command").value = state.command;
    out.textContent = "rendering…";
    $("render").disabled = true;
    poll();
  } catch (e) {
    out.textContent = e.message;
  }
}

async function poll() {
  let state;
  try {
    state = await api("render");
  } catch (e) {
    $("render-status").textContent = e.message;
    $("render").disabled = false;
    return;
  }
  place.render = state;
  const done = (state.stages || []).map((s) => `${s.name} ✓ ${Math.round(1000 * s.seconds)} ms`);
  if (state.state === "running") {
    $("render-status").textContent = [...done, `${state.stage}…`].join(", ");
    setTimeout(poll, 300);
    return;
  }
  $("render").disabled = false;
  $("render-status").textContent = state.state === "done"
    ? `written: ${state.output}/ (${state.frames} frames, ${state.seconds} s)`
    : `render failed: ${state.error}`;
}

async function copyCommand() {
  const text = $("command").value;
  try {
    await navigator.clipboard.writeText(text);
  } catch (e) {  // no clipboard permission: copy the selection the old way
    $("command").select();
    document.execCommand("copy");
  }
  $("render-status").textContent = "command copied";
}

// ---------------------------------------------------------------------------------------------
async function start() {
  try {
    const s = await api("scene");
    place.scene = s;
    place.throw = {...s.throw, spin: s.throw.spin.slice()};
    $("photo-name").textContent = `${s.photo} (${s.width}×${s.height}, depth: ${s.depth_backend})`;
    $("command").value = s.command;
    fillSelect("ball", s.throw.ball ? s.balls : ["", ...s.balls], s.throw.ball || "",
               {"": "from the shot file"});
    fillSelect("resim", s.resim_modes, s.throw.resim);
    for (const id of LAYERS) {
      $(id).width = s.width;
      $(id).height = s.height;
    }
    const img = $("photo");
    img.src = `photo?token=${encodeURIComponent(TOKEN)}`;
    await img.decode();
    wireControls();
    changed();
  } catch (e) {
    showError(`could not load the scene: ${e.message}`);
  }
}

start();
