// three.js side of the viewer: one mesh per rig, an orbit camera, wireframe / flat shading,
// compare layouts, a heat map and a read-back of the vertex positions as the GPU draws them
// (the tests compare those with blendrig.evaluate). Where the pose is summed: on a GPU, three's
// morph targets (the influences are the library's derived weights); on a software renderer
// (SwiftShader, llvmpipe), the page's CPU sum (rigmath.js Poser: only the terms whose weight
// changed), with the changed ranges of the position and normal buffers uploaded and only the
// part of the picture the change covers drawn again (renderPose): SwiftShader spends ~0.5-1 us
// per triangle and per few pixels on the CPU, a whole frame of the sample face 50-200 ms here.
import * as THREE from "./vendor/three.bundle.js";
import { OrbitControls } from "./vendor/three.bundle.js";
import { addRange, planPartial, projectAll } from "./partial.js";
import { SKIN, partColor, surface } from "./mesh.js";

export { buildMesh, buildProps, morphFits } from "./mesh.js";

// A software renderer draws at most this many pixels (the canvas is stretched over the rest):
// its frame time grows with the pixels shaded.
const SOFTWARE_PIXELS = 300_000;
// A partial redraw (Stage.renderPose) leaves vertices that moved less than this many pixels
// where they were drawn; a whole frame follows SETTLE_MS after the last change.
const TOLERANCE_PX = 0.05, SETTLE_MS = 150;

function softwareRenderer() {
  const gl = document.createElement("canvas").getContext("webgl2");
  if (!gl) return false;
  const info = gl.getExtension("WEBGL_debug_renderer_info");
  const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
  gl.getExtension("WEBGL_lose_context")?.loseContext();
  return /swiftshader|llvmpipe|softpipe|software/i.test(String(name));
}

export class Stage {
  constructor(canvas) {
    this.canvas = canvas;
    // a software renderer (no GPU: SwiftShader, llvmpipe) draws each multisample and each extra
    // pixel on the CPU: it gets no antialiasing and at most SOFTWARE_PIXELS (resize)
    this.software = softwareRenderer();
    // where the poses are summed: three's morph targets on a GPU, the page's CPU sum on a
    // software renderer (its vertex shader spent ~200 ms a frame on 57-946 morph targets);
    // ?pose=gpu or ?pose=cpu in the address chooses (the tests check both)
    const pose = new URLSearchParams(location.search).get("pose");
    this.gpuMorph = pose === "gpu" || pose === "cpu" ? pose === "gpu" : !this.software;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: !this.software, preserveDrawingBuffer: true });
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x24272c);
    this.camera = new THREE.PerspectiveCamera(30, 1, 0.01, 1000);
    this.controls = new OrbitControls(this.camera, canvas);
    this.controls.addEventListener("change", () => this.render());
    const key = new THREE.DirectionalLight(0xffffff, 2.2);
    key.position.set(0.6, 0.8, 1.0);
    const fill = new THREE.DirectionalLight(0xbcd0ff, 0.8);
    fill.position.set(-1, 0.2, 0.4);
    this.camera.add(key, fill);
    this.scene.add(this.camera, new THREE.HemisphereLight(0xffffff, 0x404048, 0.9));
    this.meshes = [];
    this.props = [];  // per mesh, its file's other meshes (a THREE.Group) or null
    this.showProps = true;
    this.pinGroup = new THREE.Group();
    this.scene.add(this.pinGroup);
    this.layout = "side";
    this.readbacks = new Map();
    this.renderMs = 0;
    this.tolerance = TOLERANCE_PX;
    this.partialRedraw = true;  // false: a whole frame after every change (to compare)
    this.wire = false;
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
    this.resize();
    this.warm();
  }

  // Compile the rigs' surface shader now, while their data downloads (in the background where
  // the browser compiles in parallel: KHR_parallel_shader_compile), not in the first frame: a
  // stand-in with the same material kind and the scene's lights, compiled, then drawn once (a
  // triangle of no area) so that the driver also builds its pipeline for that state (a
  // software renderer compiles its own code for it at the first draw).
  warm() {
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(9), 3));
    g.setAttribute("normal", new THREE.BufferAttribute(new Float32Array(9), 3));
    g.setIndex([0, 1, 2]);
    const stand = new THREE.Mesh(g, surface(SKIN[0], this.software));
    stand.frustumCulled = false;
    this.stand = stand;  // kept: its program stays cached
    this.renderer.compileAsync(stand, this.camera, this.scene).then(() => {
      if (this.hold) return;  // a load is drawing its first frame already
      this.scene.add(stand);
      this.render();
      this.scene.remove(stand);
    }).catch(() => {});
  }

  resize() {
    const el = this.canvas.parentElement, w = el.clientWidth || 640, h = el.clientHeight || 480;
    this.renderer.setPixelRatio(this.software ? Math.min(1, Math.sqrt(SOFTWARE_PIXELS / (w * h)))
      : Math.min(window.devicePixelRatio || 1, 2));
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.render();
  }

  // props[i]: mesh i's file's other meshes (buildProps), drawn whole, placed as mesh i is
  setMeshes(meshes, descs, props = []) {
    for (const m of this.meshes) { this.scene.remove(m, m.userData.part); m.geometry.dispose(); m.userData.part.geometry.dispose(); }
    for (const g of this.props) if (g) { this.scene.remove(g); g.traverse((o) => o.geometry && o.geometry.dispose()); }
    this.readbacks.clear();
    this.meshes = meshes;
    this.descs = descs;
    // each mesh's matrix is its place in the layout times its take's node motion (setMotion)
    for (const m of meshes) { m.matrixAutoUpdate = false; m.userData.motion = new THREE.Matrix4(); }
    this.props = meshes.map((m, i) => props[i] || null);
    for (const m of meshes) this.scene.add(m, m.userData.part);
    for (const g of this.props) if (g) { g.visible = this.showProps; this.scene.add(g); }
    this.arrange(this.layout);
  }

  // Every material of mesh i: its parts', then its other meshes'.
  materials(i) {
    const out = [...this.meshes[i].material], g = this.props[i];
    if (g) for (const o of g.children) out.push(o.material);
    return out;
  }

  // Show or hide the rigs' other meshes (the page's "other meshes" toggle).
  setPropsVisible(on) {
    this.showProps = on;
    for (const g of this.props) if (g) g.visible = on;
    this.render();
  }

  // "side": the rigs in a row; "overlay": all at the origin, the compare rigs see-through. A
  // compare rig of another mesh or size comes with its fit (compare.py display_fit): scaled
  // into the main rig's box, on its place.
  arrange(layout) {
    this.layout = layout;
    const [lo, hi] = this.descs[0].bbox;
    const width = (hi[0] - lo[0]) * 1.15;
    this.meshes.forEach((m, i) => {
      const fit = this.descs[i].fit, off = fit ? fit.offset : [0, 0, 0];
      m.scale.setScalar(fit ? fit.scale : 1);
      m.position.set(off[0] + (layout === "side" ? i * width : 0), off[1], off[2]);
      const g = this.props[i];
      if (g) { g.scale.copy(m.scale); g.position.copy(m.position); }
      this.place(i);
      for (const mat of this.materials(i)) {
        mat.transparent = layout === "overlay" && i > 0;
        mat.opacity = mat.transparent ? 0.55 : 1;
        mat.depthWrite = !mat.transparent;
        // drawn in front of the main rig where the two coincide (else their depths fight)
        mat.polygonOffset = mat.transparent;
        mat.polygonOffsetFactor = mat.transparent ? -1 : 0;
        mat.polygonOffsetUnits = mat.transparent ? -4 : 0;
      }
    });
    this.frame();
  }

  // Mesh i's matrix: its layout place (position, scale) times its node motion; the pins
  // (on mesh 0) move with it.
  place(i) {
    const m = this.meshes[i];
    m.matrix.compose(m.position, m.quaternion, m.scale).multiply(m.userData.motion);
    m.matrixWorldNeedsUpdate = true;
    m.userData.allMoved = true;  // every vertex moved on screen: the next frame is drawn whole
    if (i === 0) {
      this.pinGroup.matrixAutoUpdate = false;
      this.pinGroup.matrix.copy(m.matrix);
      this.pinGroup.matrixWorldNeedsUpdate = true;
    }
  }

  // The take's node motion of rig i at one frame: objects [{kind: "rig"} | {kind: "prop",
  // index}], data the matrices (16 numbers each, column by column) in that order, each from
  // where the mesh is drawn at rest (in the rig's frame) to the frame's place.
  setMotion(i, objects, data) {
    const m = this.meshes[i], g = this.props[i];
    objects.forEach((o, k) => {
      const e = data.subarray(16 * k, 16 * (k + 1));
      if (o.kind === "rig") { m.userData.motion.fromArray(e); this.place(i); return; }
      const c = g && g.children[o.index];
      if (!c) return;
      c.matrixAutoUpdate = false;
      c.matrix.fromArray(e);
      c.matrixWorldNeedsUpdate = true;
      m.userData.allMoved = true;  // a moved eye: the whole frame again
    });
  }

  frame() {
    const [lo, hi] = this.descs[0].bbox;
    const n = this.layout === "side" ? this.meshes.length : 1;
    const w = (hi[0] - lo[0]) * 1.15;
    const c = new THREE.Vector3((lo[0] + hi[0]) / 2 + (n - 1) * w / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
    // the rigs' extent in view, plus a margin, fills the height of the picture
    const size = 1.15 * Math.max(hi[1] - lo[1], (w * n) / this.camera.aspect);
    this.controls.target.copy(c);
    this.camera.position.set(c.x, c.y, hi[2] + size / (2 * Math.tan((this.camera.fov * Math.PI) / 360)));
    this.camera.near = size / 100; this.camera.far = size * 100;
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.render();
  }

  setMaterial({ wireframe, flat }) {
    this.wire = wireframe;  // a wireframe is drawn whole: its lines come from the whole index
    this.meshes.forEach((m, i) => {
      for (const mat of this.materials(i)) {
        mat.wireframe = wireframe;
        if (mat.flatShading !== flat) { mat.flatShading = flat; mat.needsUpdate = true; }
      }
    });
    this.render();
  }

  // Derived weights u (one per term) of mesh i: the mesh is posed when any changed. A hybrid
  // rig's skin turns its joints by the slider weights w (and the mute flags).
  setInfluences(i, u, w = null, muted = null) {
    const m = this.meshes[i], poser = m.userData.poser;
    if (m.userData.gpu) {  // the GPU sums the positions; the CPU pose gives the normals
      const inf = m.morphTargetInfluences;
      let changed = false;
      for (let j = 0; j < inf.length; j++) if (inf[j] !== u[j]) { inf[j] = u[j]; changed = true; }
      if (!changed) return;
      const count = poser.set(u, m.userData.cpuPos);
      if (count) this.moved(m, poser.moved, count);
      this.gpuMoved = true;
      return;
    }
    const count = poser ? poser.set(u, m.geometry.getAttribute("position").array, w, muted) : 0;
    if (count) this.moved(m, poser.moved, count);
  }

  // Vertex positions (Float32Array 3V) of mesh i: a captured frame.
  setPositions(i, p) {
    const m = this.meshes[i];
    m.geometry.getAttribute("position").array.set(p);
    this.moved(m, null);
    this.render();
  }

  // Mesh m's positions changed (vertices ids[0 .. count), or all with ids null): the normals
  // around them follow; the changed ranges of both buffers go to the GPU with the next frame,
  // and the next renderPose redraws what they cover.
  moved(m, ids, count) {
    const g = m.geometry, pos = g.getAttribute("position"), nrm = g.getAttribute("normal"), u = m.userData;
    if (u.gpu) {  // the positions buffer stays the neutral: the normals of the CPU pose only
      if (ids && count <= u.normals.V / 3) {
        u.normals.update(u.cpuPos, ids, count, nrm.array);
        addRange(nrm, u.normals.vertexIds, u.normals.nVertices);
      } else {
        u.normals.all(u.cpuPos, nrm.array);
        nrm.clearUpdateRanges();
      }
      nrm.needsUpdate = true;
      u.allMoved = true;
      g.boundingSphere = null;
      g.boundingBox = null;
      return;
    }
    if (ids && !u.allMoved && count <= u.normals.V / 3) {
      u.normals.update(pos.array, ids, count, nrm.array);
      addRange(pos, ids, count);
      addRange(nrm, u.normals.vertexIds, u.normals.nVertices);
      for (let i = 0; i < count; i++) {
        const v = ids[i];
        if (!u.moved[v]) { u.moved[v] = 1; u.movedIds[u.nMoved++] = v; }
      }
    } else {
      u.normals.all(pos.array, nrm.array);
      pos.clearUpdateRanges();
      nrm.clearUpdateRanges();
      u.allMoved = true;  // uploaded whole, drawn whole
    }
    pos.needsUpdate = true;
    nrm.needsUpdate = true;
    g.boundingSphere = null;  // picking makes them again from the pose when it needs them
    g.boundingBox = null;
  }

  // Per-vertex values `err` (Float32Array V) as colours of mesh i (null: plain colour again).
  setHeat(i, err, max) {
    const m = this.meshes[i], on = err !== null;
    let col = m.geometry.getAttribute("color");
    if (on && !col) {  // made on first use: an unused attribute still costs every draw
      col = new THREE.BufferAttribute(new Float32Array(3 * err.length), 3);
      m.geometry.setAttribute("color", col);
    }
    if (on) {
      for (let v = 0; v < err.length; v++) {
        const c = heatColor(max > 0 ? err[v] / max : 0);
        col.array[3 * v] = c[0]; col.array[3 * v + 1] = c[1]; col.array[3 * v + 2] = c[2];
      }
      col.needsUpdate = true;
    }
    for (const mat of m.material) {
      if (mat.vertexColors !== on) { mat.vertexColors = on; mat.needsUpdate = true; }
      // the errors' colours alone: a texture is set aside while they show, and handed back
      if (on && mat.map) { mat.userData.map = mat.map; mat.map = null; mat.needsUpdate = true; }
      if (!on && mat.userData.map) { mat.map = mat.userData.map; mat.userData.map = null; mat.needsUpdate = true; }
      if (on) mat.color.setHex(0xffffff);
      else mat.color.setHex(mat.userData.baseColor ?? partColor(this.descs[i].parts[m.material.indexOf(mat)].name, i));
    }
    this.render();
  }

  // Draw the whole scene.
  render() {
    if (this.hold) return;  // while a load sets the scene up: one first frame, not several
    clearTimeout(this.settle);
    const t0 = performance.now();
    this.renderer.render(this.scene, this.camera);
    this.renderMs = performance.now() - t0;
    this.partial = null;
    this.gpuMoved = false;
    for (const m of this.meshes) {
      const u = m.userData;
      for (let i = 0; i < u.nMoved; i++) u.moved[u.movedIds[i]] = 0;
      u.nMoved = 0;
      u.allMoved = false;
      u.screenOK = !u.gpu && projectAll(m, this.camera, this.renderer.domElement);
    }
  }

  // Draw the meshes after a pose change: where the renderer is software (it spends a frame's
  // time on every triangle and every pixel of the face), only the screen rectangle that the
  // moved vertices (old and new places) and the faces whose shading changed cover, with the
  // faces that overlap it, and the rest of the picture kept (preserveDrawingBuffer): the same
  // pixels as drawing everything. Vertices that moved less than `tolerance` pixels on screen
  // wait, and a whole frame follows once the sliders rest (SETTLE_MS). Elsewhere: render().
  renderPose() {
    if (this.hold) return;
    const tp = performance.now();
    const plan = this.software && !this.wire && !this.gpuMoved && this.partialRedraw
      ? planPartial(this.meshes, this.camera, this.renderer.domElement, this.tolerance) : null;
    this.planMs = performance.now() - tp;
    if (!plan) { this.render(); return; }
    if (plan.empty) { this.scheduleSettle(); return; }
    // the other meshes stay as they are: drawn whole, the scissor keeps them to the rectangle
    const t0 = performance.now(), r = this.renderer, pr = r.getPixelRatio();
    for (const m of this.meshes) { m.userData.part.visible = m.userData.part.geometry.drawRange.count > 0; m.visible = false; }
    const [x0, y0, x1, y1] = plan.rect;
    r.setScissor(x0 / pr, y0 / pr, (x1 - x0) / pr, (y1 - y0) / pr);
    r.setScissorTest(true);
    try {
      r.render(this.scene, this.camera);
    } finally {
      r.setScissorTest(false);
      for (const m of this.meshes) { m.userData.part.visible = false; m.visible = true; }
    }
    this.renderMs = performance.now() - t0;
    this.partial = { rect: plan.rect, faces: plan.faces };
    this.scheduleSettle();
  }

  // A whole frame once the poses rest: what waited under `tolerance` is drawn then.
  scheduleSettle() {
    clearTimeout(this.settle);
    if (this.tolerance > 0) this.settle = setTimeout(() => this.render(), SETTLE_MS);
  }

  // Wait until the GPU has drawn everything sent so far (a one-pixel read).
  finish() {
    const gl = this.renderer.getContext(), px = new Uint8Array(4);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
  }

  // The positions of mesh i as the GPU draws them (Float32Array 3V): the mesh's own vertex
  // buffer drawn as points into a float target, one pixel per vertex.
  readPositions(i) {
    const m = this.meshes[i], V = m.geometry.getAttribute("position").count;
    let rb = this.readbacks.get(i);
    if (!rb) {
      const W = Math.min(V, 2048), H = Math.ceil(V / W);
      const target = new THREE.WebGLRenderTarget(W, H, { type: THREE.FloatType, format: THREE.RGBAFormat,
        minFilter: THREE.NearestFilter, magFilter: THREE.NearestFilter, depthBuffer: false });
      const material = new THREE.ShaderMaterial({
        uniforms: { uSize: { value: new THREE.Vector2(W, H) } },
        vertexShader: `#include <common>
          #include <morphtarget_pars_vertex>
          uniform vec2 uSize;
          varying vec3 vPos;
          void main() {
            #include <begin_vertex>
            #include <morphtarget_vertex>
            vPos = transformed;
            int w = int(uSize.x);
            vec2 px = vec2(float(gl_VertexID % w), float(gl_VertexID / w)) + 0.5;
            gl_Position = vec4(px / uSize * 2.0 - 1.0, 0.0, 1.0);
            gl_PointSize = 1.0;
          }`,
        fragmentShader: `varying vec3 vPos; void main() { gl_FragColor = vec4(vPos, 1.0); }`,
      });
      const points = new THREE.Points(m.geometry, material);
      points.frustumCulled = false;
      const scene = new THREE.Scene();
      scene.add(points);
      rb = { target, points, scene, camera: new THREE.Camera(), W, H, buf: new Float32Array(W * H * 4) };
      this.readbacks.set(i, rb);
    }
    rb.points.morphTargetInfluences = m.morphTargetInfluences;  // the GPU path: morphed as drawn
    this.renderer.setRenderTarget(rb.target);
    this.renderer.render(rb.scene, rb.camera);
    this.renderer.readRenderTargetPixels(rb.target, 0, 0, rb.W, rb.H, rb.buf);
    this.renderer.setRenderTarget(null);
    const out = new Float32Array(3 * V);
    for (let v = 0; v < V; v++) { out[3 * v] = rb.buf[4 * v]; out[3 * v + 1] = rb.buf[4 * v + 1]; out[3 * v + 2] = rb.buf[4 * v + 2]; }
    return out;
  }

  // Where point p ([x, y, z], mesh i's own frame) is on screen (client pixels).
  projectPoint(i, p) {
    const q = this.meshes[i].localToWorld(new THREE.Vector3(...p)).project(this.camera);
    const r = this.canvas.getBoundingClientRect();
    return { x: r.left + (q.x + 1) / 2 * r.width, y: r.top + (1 - q.y) / 2 * r.height };
  }

  // Where vertex `v` of mesh i (as posed) is on screen.
  project(i, v) {
    const p = this.meshes[i].getVertexPosition(v, new THREE.Vector3());
    this.meshes[i].localToWorld(p);
    p.project(this.camera);
    const r = this.canvas.getBoundingClientRect();
    return { x: r.left + (p.x + 1) / 2 * r.width, y: r.top + (1 - p.y) / 2 * r.height };
  }

  // The nearest vertex of mesh i under client point (x, y), or null.
  pick(i, x, y) {
    const r = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((x - r.left) / r.width) * 2 - 1, -((y - r.top) / r.height) * 2 + 1);
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const hit = ray.intersectObject(this.meshes[i], false)[0];
    if (!hit) return null;
    // an eyeball or a tooth in front of the face: no pin (the ray would pass the socket and
    // pin the back of the head)
    const g = this.props[i], prop = g && g.visible ? ray.intersectObject(g, true)[0] : null;
    if (prop && prop.distance < hit.distance) return null;
    const local = this.meshes[i].worldToLocal(hit.point.clone());
    let best = null, bestD = Infinity;
    for (const v of [hit.face.a, hit.face.b, hit.face.c]) {
      const d = this.meshes[i].getVertexPosition(v, new THREE.Vector3()).distanceTo(local);
      if (d < bestD) { bestD = d; best = v; }
    }
    return { vertex: best, point: this.meshes[i].getVertexPosition(best, new THREE.Vector3()) };
  }

  // The point under client (x, y) on the plane through `through` facing the camera; with i,
  // both points in mesh i's own frame (a pin's, as the mesh moves with its take).
  onViewPlane(x, y, through, i = null) {
    const r = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((x - r.left) / r.width) * 2 - 1, -((y - r.top) / r.height) * 2 + 1);
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const normal = this.camera.getWorldDirection(new THREE.Vector3());
    const m = i === null ? null : this.meshes[i];
    const at = m ? m.localToWorld(through.clone()) : through;
    const plane = new THREE.Plane().setFromNormalAndCoplanarPoint(normal, at);
    const hit = ray.ray.intersectPlane(plane, new THREE.Vector3());
    return hit && m ? m.worldToLocal(hit) : hit;
  }

  showPins(points, size) {
    this.pinGroup.clear();
    const geo = new THREE.SphereGeometry(size, 12, 8);
    const mat = new THREE.MeshBasicMaterial({ color: 0xffd84a, depthTest: false });
    for (const p of points) {
      const s = new THREE.Mesh(geo, mat);
      s.position.copy(p);
      s.renderOrder = 10;
      this.pinGroup.add(s);
    }
  }
}

// Blue (0) through green and yellow to red (1): the heat map and its colour bar.
export function heatColor(t) {
  t = Math.min(Math.max(t, 0), 1);
  const stops = [[0.1, 0.2, 0.9], [0.1, 0.8, 0.8], [0.2, 0.85, 0.2], [0.95, 0.85, 0.1], [0.9, 0.1, 0.1]];
  const s = t * (stops.length - 1), i = Math.min(Math.floor(s), stops.length - 2), f = s - i;
  return [0, 1, 2].map((c) => stops[i][c] * (1 - f) + stops[i + 1][c] * f);
}
