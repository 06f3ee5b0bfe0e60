// The viewer page: sliders, pins, playback, compare, export. The server (blendrig.viewer)
// sends the rigs and solves the drags; the page evaluates poses on the CPU with the library's
// derived weights (rigmath.js) and draws them (scene.js).
import { Stage, buildMesh, buildProps, heatColor, morphFits } from "./scene.js";
import { driveWeights, expandWeights, mapWeights } from "./rigmath.js";
import { Timeline } from "./timeline.js";
import { ask, getBytes, getJSON, streamBytes } from "./net.js";
import { buildSliders, filterSliders, syncSliders as showWeights } from "./sliders.js";

const $ = (id) => document.getElementById(id);
const state = { session: null, rigs: [], w: null, history: [], pins: [], seq: 0, pending: new Map(),
  heat: false, lastDrag: null, l2: 1, prior: "least", flat: false, wire: false };
let stage, socket, timeline;

function banner(text, kind = "error") {
  const b = $("banner");
  b.textContent = text;
  b.className = kind;
  b.hidden = !text;
}

// ------------------------------------------------------------------ server
function connect() {
  socket = new WebSocket(`ws://${location.host}/ws`);
  socket.binaryType = "arraybuffer";
  socket.onmessage = (ev) => onMessage(ev.data);
  socket.onopen = () => { if (timeline && timeline.live) liveBacklog(); };  // frames missed while away
  socket.onclose = (ev) => {
    for (const [, p] of state.pending) p.reject(new Error("the connection closed"));
    state.pending.clear();
    if (ev.code === 1009) banner("the server refused a message that was too large");
    setTimeout(connect, 500);  // the server restarts or the network blips: try again
  };
}

// Send `msg` and resolve with the answer of the same seq.
function request(msg) {
  msg.seq = ++state.seq;
  return new Promise((resolve, reject) => {
    if (!socket || socket.readyState !== WebSocket.OPEN) { reject(new Error("not connected")); return; }
    state.pending.set(msg.seq, { resolve, reject });
    socket.send(JSON.stringify(msg));
  });
}

function onMessage(data) {
  if (data instanceof ArrayBuffer) {
    const [kind, seq, rig] = new Uint32Array(data, 0, 3);
    const p = state.pending.get(seq);
    state.pending.delete(seq);
    if (kind === 1 && p) p.resolve({ rig, errors: new Float32Array(data, 12) });
    if (kind === 2 && p) p.resolve({ rig, positions: new Float32Array(data, 12) });
    if (kind === 3 && p) {  // the live frames so far: [3, seq, 0, first n, T, K], times, weights, heads
      const [, , , first, T, K] = new Uint32Array(data, 0, 6), at = 24 + 8 * T + 4 * T * K;
      p.resolve({ first, T, K, times: new Float64Array(data, 24, T), weights: new Float32Array(data, 24 + 8 * T, T * K),
        heads: data.byteLength >= at + 12 * T ? new Float32Array(data, at, 3 * T) : null });
    }
    return;
  }
  const msg = JSON.parse(data);
  if (msg.type === "rig_changed") { reload(`added target ${msg.name}`); }
  if (msg.type === "live") { liveFrame(msg); return; }
  if (msg.type === "live_status") { banner(msg.message, msg.state === "waiting" ? "error" : "info"); state.live = msg.state; return; }
  const p = state.pending.get(msg.seq);
  state.pending.delete(msg.seq);
  if (!p) return;
  if (msg.type === "error") { banner(msg.message); p.reject(new Error(msg.message)); } else p.resolve(msg);
}

// ------------------------------------------------------------------ pose
function applyWeights(opts = {}) {
  const main = state.rigs[0];
  if (!state.posable) return;  // the deltas are still on their way: load() applies them
  driveWeights(main.desc, state.w);  // driven targets follow their drivers (rig.drive)
  stage.setInfluences(0, expandWeights(main.desc, state.w), state.w, main.desc.muted);
  for (let i = 1; i < state.rigs.length; i++) {
    const d = state.rigs[i].desc;
    if (!d.sequence) {
      const wi = mapWeights(d.map, state.w);
      stage.setInfluences(i, expandWeights(d, wi), wi, d.muted);
    }
  }
  if (!opts.quiet) showWeights(state.w);
  else if (main.desc.drivers.length) showWeights(state.w, main.desc.drivers.map((d) => d.target));
  if (opts.draw !== false) stage.renderPose();
  if (state.heat) scheduleHeat();
}

function setWeights(w, opts = {}) {
  if (opts.record !== false) pushHistory();
  state.w = Float64Array.from(w);
  applyWeights(opts);
}

function pushHistory() {
  state.history.push(Float64Array.from(state.w));
  if (state.history.length > 200) state.history.shift();
}

function undo() {
  const w = state.history.pop();
  if (w) { state.w = w; applyWeights(); }
}

// ------------------------------------------------------------------ pins
function pinSize() {
  const [lo, hi] = state.rigs[0].desc.bbox;
  return Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 180;
}

function showPins() { stage.showPins(state.pins.map((p) => p.target), pinSize()); stage.render(); }

async function startDrag(ev) {
  let index = state.pins.findIndex((p) => {
    const s = stage.project(0, p.vertex);
    return Math.hypot(s.x - ev.clientX, s.y - ev.clientY) < 8;
  });
  if (index < 0) {
    const hit = stage.pick(0, ev.clientX, ev.clientY);
    if (!hit) return;
    state.pins.push({ vertex: hit.vertex, target: hit.point.clone() });
    index = state.pins.length - 1;
  }
  stage.controls.enabled = false;
  pushHistory();
  const msg = { type: "pin", weights: Array.from(state.w), vertex_ids: state.pins.map((p) => p.vertex), l2_scale: state.l2, prior: state.prior };
  const drag = { index, w0: Array.from(state.w), vertex_ids: msg.vertex_ids, l2_scale: state.l2, positions: null, busy: true, next: null };
  state.drag = drag;
  try {
    const ans = await request(msg);
    // the solver's pins start where the (linear) face has them; an existing pin keeps its target
    ans.positions.forEach((p, i) => { if (i === index) state.pins[i].target.set(...p); });
  } catch (e) { endDrag(); return; }
  drag.busy = false;
  showPins();
  if (drag.next) sendDrag(drag.next);
}

function sendDrag(point) {
  const drag = state.drag;
  if (!drag) return;
  if (drag.busy) { drag.next = point; return; }  // one solve in flight; the latest point waits
  drag.next = null;
  drag.busy = true;
  state.pins[drag.index].target.copy(point);
  const positions = state.pins.map((p) => [p.target.x, p.target.y, p.target.z]);
  const t0 = performance.now();
  request({ type: "drag", positions }).then((ans) => {
    state.roundTripMs = performance.now() - t0;
    drag.positions = positions;
    state.lastDrag = { w0: drag.w0, vertex_ids: drag.vertex_ids, l2_scale: drag.l2_scale, positions, weights: ans.weights };
    state.w = Float64Array.from(ans.weights);
    applyWeights();
    showPins();
  }).catch(() => {}).finally(() => { drag.busy = false; if (drag.next) sendDrag(drag.next); });
}

function moveDrag(ev) {
  if (!state.drag) return;
  const p = stage.onViewPlane(ev.clientX, ev.clientY, state.pins[state.drag.index].target, 0);
  if (p) sendDrag(p);
}

function endDrag() {
  if (!state.drag) return;
  const drag = state.drag;
  state.drag = null;
  stage.controls.enabled = true;
  const finish = () => request({ type: "release" }).catch(() => {});
  if (drag.busy) setTimeout(finish, 50); else finish();
}

// ------------------------------------------------------------------ compare and heat
// Captured sequences follow the timeline: frame t of each, fetched from the server (the latest
// one asked for wins while an answer is on its way).
const frames = { busy: false, next: null, shown: -1 };
async function showFrame(t) {
  const seqs = state.rigs.map((r, i) => (r.desc.sequence ? i : -1)).filter((i) => i > 0);
  if (!seqs.length) return;
  if (frames.busy) { frames.next = t; return; }
  frames.busy = true;
  try {
    for (const i of seqs) {
      const ans = await request({ type: "frame", rig: i, frame: t });
      stage.setPositions(i, ans.positions);
    }
    frames.shown = t;
    if (state.heat) scheduleHeat();
  } catch (e) { /* said in the banner */ }
  frames.busy = false;
  if (frames.next !== null) { const n = frames.next; frames.next = null; showFrame(n); }
}

let heatTimer = null;
function scheduleHeat() {
  clearTimeout(heatTimer);
  heatTimer = setTimeout(updateHeat, 60);  // one server evaluation per pause, not per event
}

async function updateHeat() {
  const i = +$("heat-rig").value || 1;
  for (let j = 1; j < state.rigs.length; j++) if (j !== i) stage.setHeat(j, null);
  if (!state.heat || i >= state.rigs.length) { for (let j = 1; j < state.rigs.length; j++) stage.setHeat(j, null); $("colorbar").hidden = true; return; }
  try {
    const msg = { type: "heat", rig: i, weights: Array.from(state.w) };
    if (state.rigs[i].desc.sequence) msg.frame = Math.max(frames.shown, 0);
    const ans = await request(msg);
    let max = 0;
    for (const e of ans.errors) if (e > max) max = e;
    stage.setHeat(i, ans.errors, max);
    drawColorbar(max);
  } catch (e) { state.heat = false; $("heat").checked = false; }
}

function drawColorbar(max) {
  const bar = $("colorbar"), c = bar.querySelector("canvas"), g = c.getContext("2d");
  for (let x = 0; x < c.width; x++) {
    const [r, gg, b] = heatColor(x / (c.width - 1));
    g.fillStyle = `rgb(${r * 255},${gg * 255},${b * 255})`;
    g.fillRect(x, 0, 1, c.height);
  }
  const units = state.rigs[0].desc.units || "";
  $("cb-min").textContent = `0 ${units}`;
  $("cb-max").textContent = `${max.toPrecision(3)} ${units}`;
  bar.hidden = false;
}

// ------------------------------------------------------------------ export
async function exportFile(what, format) {
  const frames = what === "pose" ? [Array.from(state.w)] : [...state.history.map((w) => Array.from(w)), Array.from(state.w)];
  const note = `writing ${what}.${format}…`;
  banner(note, "info");  // a face's glb takes a second or more
  const r = await fetch("/api/export", { method: "POST", headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ what, format, frames, fps: 1 }) });
  if (!r.ok) { banner((await r.json().catch(() => ({}))).error || `export failed: HTTP ${r.status}`); return; }
  if ($("banner").textContent === note) banner("");
  const a = document.createElement("a");
  a.href = URL.createObjectURL(await r.blob());
  a.download = `${what}.${format}`;
  a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}

// ------------------------------------------------------------------ start
let early = { session: ask("/api/session"), rig: ask("/api/rig/0.bin") };

async function load() {
  const t0 = performance.now();
  const marks = { start: t0 };
  const first = early || {};
  early = null;
  const session = await getJSON("/api/session", first.session);
  state.session = session;
  state.posable = false;
  const main = session.rigs[0], L = main.layout;
  const gpu = (d) => stage.gpuMorph && morphFits(stage.renderer, d.terms.length);
  // the neutral and the faces first (the layout's first arrays): a rig shown at the neutral
  // is drawn before its deltas arrive; a posed one, three's morph targets and compare rigs wait
  const headBytes = Math.max(L.neutral[0] + 4 * L.neutral[1], L.faces[0] + 4 * L.faces[1]);
  // a glb's other meshes (eyes, teeth: no targets), drawn still beside the rig's: asked for
  // as soon as the session says there are some, beside the rig's bytes (failing, the rig is
  // drawn without them: they are scenery)
  const props = Promise.all(session.rigs.map((r) => (r.props.length
    ? getBytes(`/api/rig/${r.index}/props.bin`).catch(() => null) : null)));
  const stream0 = await streamBytes("/api/rig/0.bin", first.rig, headBytes);
  const early0 = !gpu(main) && session.rigs.length === 1 && main.default_weights.every((v) => v === 0);
  const rest = Promise.all(session.rigs.slice(1).map((r) => getBytes(`/api/rig/${r.index}.bin`)));
  await (early0 ? stream0.head : stream0.done);
  const bufs = [stream0.buf, ...await rest], propBufs = await props;
  marks.data = performance.now();
  state.rigs = session.rigs.map((desc, i) => ({ desc, mesh: buildMesh(desc, bufs[i], i,
    { software: stage.software, gpuMorph: gpu(desc), textureUrl: (k) => `/api/rig/${desc.index}/texture/${k}.png`,
      onTexture: () => stage.render() }),
  props: propBufs[i] ? buildProps(desc, propBufs[i], i, stage.software, {
    textureUrl: (k) => `/api/rig/${desc.index}/props/texture/${k}.png`, onTexture: () => stage.render() }) : null }));
  stage.hold = true;
  try {
    setUp(session);
  } finally {
    stage.hold = false;
  }
  marks.built = performance.now();
  if (session.animation) await loadAnimation(session);
  else if (session.live) {
    timeline = timeline || new Timeline($("timeline"), (w, t) => {
      turnHead(timeline.head(t));
      if (w) { state.w = Float64Array.from(w); applyWeights(); }
    });
    if (!timeline.live) timeline.startLive(session.rigs[0].K, session.rigs[0].names);
    liveBacklog();  // the take so far (a reload, a second tab, a new target: all of it again)
  }
  if (!early0) state.posable = true;
  applyWeights();
  stage.finish();
  state.loadMs = performance.now();  // since navigation start: page load to first frame
  state.dataMs = performance.now() - t0;
  if (early0) {
    await stream0.done;  // the deltas: now the sliders pose (a move made meanwhile is drawn now)
    state.posable = true;
    applyWeights();
  }
  state.readyMs = performance.now();  // since navigation start: sliders, pins and playback work
  // where the first load went (ms): page and modules parsed, renderer made, data fetched (the
  // requests sent before the renderer), meshes built, first frame drawn
  const [s0, s1] = state.stageAt;
  state.loadSteps = { modules: s0, renderer: s1 - s0, data: marks.data - s1, build: marks.built - marks.data,
    firstFrame: state.loadMs - marks.built };
}

function setUp(session) {
  stage.setMeshes(state.rigs.map((r) => r.mesh), session.rigs, state.rigs.map((r) => r.props));
  const propNames = [...new Set(session.rigs.flatMap((r) => r.props.map((p) => p.name)))];
  $("props-controls").hidden = !propNames.length;
  $("props-controls").title = `the file's meshes without targets, drawn still as it places them: ${propNames.join(", ")}`;
  const main = session.rigs[0];
  // a target added in this session: the poses so far (and the undo history) get its slider at 0
  const pad = (w) => Float64Array.from([...w, ...new Array(Math.max(main.K - w.length, 0)).fill(0)]);
  state.w = state.w && state.w.length <= main.K ? pad(state.w) : Float64Array.from(main.default_weights);
  state.history = state.history.filter((w) => w.length <= main.K).map(pad);
  buildSliders(main, {
    start: pushHistory,
    input: (k, v) => { state.w[k] = v; applyWeights({ quiet: true }); },
    entry: (k, v) => { pushHistory(); state.w[k] = v; applyWeights(); },
    pick: (k, on) => timeline && timeline.select(k, on),
  });
  $("title").textContent = `${main.label} · ${main.V.toLocaleString()} vertices · ${main.K} targets` +
    (main.terms.length > main.K ? ` (+${main.terms.length - main.K} in-betweens/combinations)` : "");
  // a heat map compares vertex by vertex: offered for the compare rigs with the same vertices
  const heated = session.rigs.slice(1).filter((r) => r.V === main.V);
  $("heat-controls").hidden = !heated.length;
  $("heat-rig").replaceChildren(...heated.map((r) => {
    const o = document.createElement("option");
    o.value = r.index;
    o.textContent = `vs ${r.label}`;
    return o;
  }));
  $("layout").disabled = session.rigs.length < 2;
  if (session.errors.length) banner(session.errors.join("\n"));
  $("pin-note").hidden = main.linear && !main.drivers.length;
  if (session.prior) { $("prior").hidden = false; $("prior").options[1].textContent = session.prior; }
}

// A frame of the --live stream (the server relays it, mapped onto the main rig, numbered n):
// played through the timeline like a recorded one. The frames before this page opened come
// from the server's backlog (liveBacklog); frames that arrive while it is on its way wait,
// and a frame already in it (n below live.next) is not appended twice.
const live = { next: 0, asking: false, held: [] };
function liveFrame(msg) {
  const main = state.rigs[0];
  if (live.asking || !timeline || !timeline.live || !main) {
    live.held.push(msg);
    if (live.held.length > 4096) live.held.shift();  // the backlog has them too
    return;
  }
  if (msg.n < live.next || msg.weights.length !== main.desc.K) return;  // had it, or an old rig
  live.next = msg.n + 1;
  state.liveFrames = (state.liveFrames || 0) + 1;
  timeline.append(msg.time, msg.weights, msg.head);
}

// A live frame's head angles [yaw, pitch, roll] (radians; null: none, the head stays): each rig
// from a glb turns what follows its head about the head's pivot (the server's live_head),
// R = R_y(-yaw) R_x(pitch) R_z(-roll) as blendrig.animation.rotations has it.
function turnHead(a) {
  if (!a) return;
  const [cy, sy] = [Math.cos(-a[0]), Math.sin(-a[0])], [cp, sp] = [Math.cos(a[1]), Math.sin(a[1])];
  const [cr, sr] = [Math.cos(-a[2]), Math.sin(-a[2])];
  // rows of R_y R_x R_z
  const R = [[cy * cr + sy * sp * sr, -cy * sr + sy * sp * cr, sy * cp],
             [cp * sr, cp * cr, -sp],
             [-sy * cr + cy * sp * sr, sy * sr + cy * sp * cr, cy * cp]];
  state.rigs.forEach((r, i) => {
    const h = r.desc.live_head;
    if (!h || i >= stage.meshes.length) return;
    const o = h.pivot, e = new Float32Array(16 * h.objects.length);
    for (let k = 0; k < h.objects.length; k++) {
      for (let c = 0; c < 3; c++) for (let row = 0; row < 3; row++) e[16 * k + 4 * c + row] = R[row][c];
      for (let row = 0; row < 3; row++) e[16 * k + 12 + row] = o[row] - (R[row][0] * o[0] + R[row][1] * o[1] + R[row][2] * o[2]);
      e[16 * k + 15] = 1;
    }
    stage.setMotion(i, h.objects, e);
  });
}

async function liveBacklog() {
  if (live.asking) return;
  live.asking = true;
  try {
    const ans = await request({ type: "live_backlog" });
    const main = state.rigs[0].desc;
    if (ans.K === main.K) {
      timeline.setLive(ans.times, ans.weights, ans.K, main.names, ans.heads);
      live.next = ans.first + ans.T;
      state.liveFrames = ans.T;
    }
  } catch (e) { /* not connected yet: asked again when the socket opens */ }
  live.asking = false;
  const held = live.held;
  live.held = [];
  for (const m of held) liveFrame(m);
}

async function loadAnimation(session) {
  const main = session.rigs[0];
  const [anim, ...motion] = await Promise.all([
    session.animation.weights ? getBytes("/api/animation.bin").then((b) => new Float32Array(b)) : null,
    ...session.rigs.map((r) => (r.motion ? getBytes(`/api/rig/${r.index}/motion.bin`)
      .then((b) => ({ objects: r.motion.objects, data: new Float32Array(b) })) : null))]);
  state.motion = motion;
  timeline = timeline || new Timeline($("timeline"), (w, t) => {
    moveNodes(t, !w);
    if (w) { state.w = Float64Array.from(w); applyWeights(); }
    showFrame(t);
  });
  timeline.setData(session.animation, anim, main.K, main.names);
  moveNodes(timeline.frame, true);
  showFrame(timeline.frame);
}

// The take's head and eye motion at frame t (each rig and its file's other meshes); draw: a
// frame now (else the weights that follow draw it).
function moveNodes(t, draw) {
  if (!state.motion || !(t >= 0)) return;
  let any = false;
  state.motion.forEach((m, i) => {
    if (!m || i >= stage.meshes.length) return;
    const n = m.objects.length, f = Math.min(t, m.data.length / (16 * n) - 1);
    stage.setMotion(i, m.objects, m.data.subarray(16 * n * f, 16 * n * (f + 1)));
    any = true;
  });
  if (any && draw) stage.render();
}

async function reload(note) {
  try { await load(); banner(note, "info"); } catch (e) { banner(`cannot load the rig: ${e.message}`); }
}

function main() {
  const t0 = performance.now();
  stage = new Stage($("canvas"));
  state.stageAt = [t0, performance.now()];
  $("search").addEventListener("input", (e) => filterSliders(e.target.value));
  $("wire").addEventListener("change", (e) => { state.wire = e.target.checked; stage.setMaterial({ wireframe: state.wire, flat: state.flat }); });
  $("flat").addEventListener("change", (e) => { state.flat = e.target.checked; stage.setMaterial({ wireframe: state.wire, flat: state.flat }); });
  $("layout").addEventListener("change", (e) => { stage.arrange(e.target.value); stage.setMaterial({ wireframe: state.wire, flat: state.flat }); });
  $("heat").addEventListener("change", (e) => { state.heat = e.target.checked; updateHeat(); });
  $("props").addEventListener("change", (e) => stage.setPropsVisible(e.target.checked));
  $("heat-rig").addEventListener("change", () => updateHeat());
  $("reset").addEventListener("click", () => setWeights(state.rigs[0].desc.default_weights));
  $("undo").addEventListener("click", undo);
  $("l2").addEventListener("input", (e) => { state.l2 = 10 ** +e.target.value; $("l2-value").textContent = `×${state.l2.toPrecision(2)}`; });
  $("clear-pins").addEventListener("click", () => { state.pins = []; showPins(); });
  $("prior").addEventListener("change", (e) => { state.prior = e.target.value; });
  $("pin-mode").addEventListener("change", (e) => { stage.canvas.classList.toggle("pinning", e.target.checked); });
  $("new-target").addEventListener("click", () => {
    const name = $("target-name").value.trim();
    request({ type: "new_target", name, weights: Array.from(state.w) }).catch(() => {});
  });
  $("save").addEventListener("click", () => {
    if (state.session.can_save) request({ type: "save" }).then((a) => banner(`saved ${a.path}`, "info")).catch(() => {});
    else exportFile("rig", "glb");
  });
  $("export").addEventListener("click", () => { const [what, fmt] = $("export-what").value.split("."); exportFile(what, fmt); });
  const canvas = stage.canvas;
  canvas.addEventListener("pointerdown", (ev) => { if ($("pin-mode").checked && ev.button === 0) { ev.preventDefault(); startDrag(ev); } }, true);
  window.addEventListener("pointermove", moveDrag);
  window.addEventListener("pointerup", endDrag);
  window.addEventListener("keydown", (ev) => {
    if (ev.target.tagName === "INPUT") return;
    if ((ev.ctrlKey || ev.metaKey) && ev.key === "z") undo();
    if (ev.key === "p") $("pin-mode").click();
  });
  connect();
  window.blendrig = {
    state, stage,
    ready: load().then(() => true, (e) => { banner(`cannot load the rig: ${e.message}`); throw e; }),
    weights: () => Array.from(state.w),
    positions: (i = 0) => Array.from(stage.readPositions(i)),
    project: (v) => stage.project(0, v),
    projectPoint: (p, i = 0) => stage.projectPoint(i, p),
    // the other meshes of rig i drawn: [{ name, V, visible }]
    props: (i = 0) => (stage.props[i] ? stage.props[i].children.map((m) => ({ name: m.name,
      V: m.geometry.getAttribute("position").count, visible: stage.props[i].visible })) : []),
    meshes: () => stage.meshes.length,
    // rig i's node motion as drawn (16 numbers, column by column): its mesh's and its other
    // meshes' (rig, props), and the world matrix of its mesh (its layout place included)
    matrices: (i = 0) => ({ rig: Array.from(stage.meshes[i].userData.motion.elements),
      world: Array.from(stage.meshes[i].matrixWorld.elements),
      props: stage.props[i] ? stage.props[i].children.map((c) => Array.from(c.matrix.elements)) : [] }),
    // where mesh i's pose is summed: "gpu" (three's morph targets) or "cpu"
    posedOn: (i = 0) => (stage.meshes[i].userData.gpu ? "gpu" : "cpu"),
    connected: () => socket && socket.readyState === WebSocket.OPEN,
    frame: () => (timeline ? timeline.frame : -1),
    shownFrame: () => frames.shown,  // the captured sequences' frame on screen
    // time from a slider's input event to the frame drawn (the GPU done), in ms
    timeSlider(k, v) {
      const el = document.querySelector(`#sliders input[type=range][data-k="${k}"]`);
      const t0 = performance.now();
      el.value = v;
      el.dispatchEvent(new Event("input"));
      stage.finish();
      return performance.now() - t0;
    },
    // time (ms) of the pose alone for slider k at v: derived weights, the CPU sum and the
    // normals of every rig (drawn with the next frame)
    timePose(k, v) {
      const t0 = performance.now();
      state.w[k] = v;
      applyWeights({ quiet: true, draw: false });
      return performance.now() - t0;
    },
    // how many bytes of the picture change when the whole frame is drawn again (0: the last
    // partial redraw drew exactly what a whole frame draws); partial: whether the last was one
    redrawDiff() {
      const gl = stage.renderer.getContext(), W = gl.drawingBufferWidth, H = gl.drawingBufferHeight;
      const read = () => { const px = new Uint8Array(4 * W * H); gl.readPixels(0, 0, W, H, gl.RGBA, gl.UNSIGNED_BYTE, px); return px; };
      const partial = !!stage.partial, a = read();
      stage.render();
      const b = read();
      let n = 0;
      for (let i = 0; i < a.length; i++) if (a[i] !== b[i]) n++;
      return { partial, diff: n };
    },
    // the drawing buffer's size in pixels [width, height]
    bufferSize: () => [stage.renderer.domElement.width, stage.renderer.domElement.height],
    // round trips (ms) of n drag updates of a pin on vertex v, moved 1/1000 of the rig's size
    // each time: page -> server solve -> page, the answer parsed (no drawing)
    async timeDrag(v, n) {
      const [lo, hi] = state.rigs[0].desc.bbox, step = (hi[1] - lo[1]) / 1000;
      const pinned = await request({ type: "pin", weights: Array.from(state.w), vertex_ids: [v], l2_scale: 1 });
      const [x, y, z] = pinned.positions[0], ms = [];
      for (let i = 1; i <= n; i++) {
        const t0 = performance.now();
        await request({ type: "drag", positions: [[x, y - i * step, z]] });
        ms.push(performance.now() - t0);
      }
      await request({ type: "release" });
      return ms;
    },
  };
}

main();
