// three.js side of the viewer: one mesh per rig, posed on the CPU (rigmath.js Poser: the terms
// whose weight changed are summed into one position buffer, the normals made from it, both
// uploaded once per change; a software renderer spent most of a frame on three's morph-target
// vertex shader), an orbit camera, wireframe / flat shading, compare layouts, a heat map and a
// read-back of the vertex positions from the GPU's own buffer (the tests compare those with
// blendrig.evaluate).
import * as THREE from "./vendor/three.module.js";
import { OrbitControls } from "./vendor/OrbitControls.js";
import { Poser, vertexNormals } from "./rigmath.js";

const PART_COLORS = [
  [/eye|pupil|iris|cornea/i, 0xf4f1ea], [/teeth|tooth/i, 0xf2ecd8],
  [/tongue|gum|mouth/i, 0xc9787a], [/lash|brow|hair/i, 0x3b2f2a],
];
const SKIN = [0xe0b9a3, 0x9fc0d8, 0xb8d89f, 0xd8c59f];  // the main rig, then compare rigs
// A software renderer draws at most this many pixels (the canvas is stretched over the rest):
// its frame time grows with the pixels shaded.
const SOFTWARE_PIXELS = 300_000;

function partColor(name, index) {
  for (const [re, c] of PART_COLORS) if (re.test(name)) return c;
  return SKIN[index % SKIN.length];
}

function view(buf, [offset, size, type]) {
  return type === "uint32" ? new Uint32Array(buf, offset, size) : new Float32Array(buf, offset, size);
}

// The surface material of part colour `color`: Lambert where the renderer is software (its
// shader compiles and shades several times faster there than three's physically based one).
function surface(color, software) {
  return software ? new THREE.MeshLambertMaterial({ color, side: THREE.DoubleSide })
    : new THREE.MeshStandardMaterial({ color, roughness: 0.62, metalness: 0.0, side: THREE.DoubleSide });
}

// The mesh of rig description `desc` from its binary data `buf` (ArrayBuffer), at the neutral.
export function buildMesh(desc, buf, index, { software = false } = {}) {
  const L = desc.layout, V = desc.V, n = desc.terms.length;
  const neutral = view(buf, L.neutral), faces = view(buf, L.faces);
  const g = new THREE.BufferGeometry();
  const pos = new THREE.BufferAttribute(new Float32Array(neutral), 3).setUsage(THREE.DynamicDrawUsage);
  g.setAttribute("position", pos);
  g.setAttribute("normal", new THREE.BufferAttribute(vertexNormals(pos.array, faces, new Float32Array(3 * V)), 3)
    .setUsage(THREE.DynamicDrawUsage));
  g.setIndex(new THREE.BufferAttribute(faces, 1));
  const materials = desc.parts.map((p, i) => {
    g.addGroup(p.faces[0] * 3, (p.faces[1] - p.faces[0]) * 3, i);
    return surface(partColor(p.name, index), software);
  });
  const mesh = new THREE.Mesh(g, materials);
  mesh.frustumCulled = false;  // poses move vertices beyond the neutral's bounds
  mesh.name = desc.label;
  // a captured sequence has no terms: its positions come frame by frame (setPositions)
  const terms = L.deltas ? { deltas: view(buf, L.deltas) }
    : { starts: view(buf, L.delta_starts), ids: view(buf, L.delta_ids), values: view(buf, L.delta_values) };
  mesh.userData = { faces, poser: n > 0 ? new Poser(neutral, terms, n) : null };
  return mesh;
}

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
    this.pinGroup = new THREE.Group();
    this.scene.add(this.pinGroup);
    this.layout = "side";
    this.readbacks = new Map();
    this.renderMs = 0;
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

  setMeshes(meshes, descs) {
    for (const m of this.meshes) { this.scene.remove(m); m.geometry.dispose(); }
    this.readbacks.clear();
    this.meshes = meshes;
    this.descs = descs;
    for (const m of meshes) this.scene.add(m);
    this.arrange(this.layout);
  }

  // "side": the rigs in a row; "overlay": all at the origin, the compare rigs as wireframes.
  arrange(layout) {
    this.layout = layout;
    const [lo, hi] = this.descs[0].bbox;
    const width = (hi[0] - lo[0]) * 1.15;
    this.meshes.forEach((m, i) => {
      m.position.x = layout === "side" ? i * width : 0;
      for (const mat of m.material) {
        mat.transparent = layout === "overlay" && i > 0;
        mat.opacity = mat.transparent ? 0.55 : 1;
        mat.depthWrite = !mat.transparent;
      }
    });
    this.frame();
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
    this.meshes.forEach((m) => {
      for (const mat of m.material) {
        mat.wireframe = wireframe;
        if (mat.flatShading !== flat) { mat.flatShading = flat; mat.needsUpdate = true; }
      }
    });
    this.render();
  }

  // Derived weights u (one per term) of mesh i: the mesh is posed when any changed.
  setInfluences(i, u) {
    const m = this.meshes[i], poser = m.userData.poser;
    if (poser && poser.set(u, m.geometry.getAttribute("position").array)) this.moved(m);
  }

  // Vertex positions (Float32Array 3V) of mesh i: a captured frame.
  setPositions(i, p) {
    const m = this.meshes[i];
    m.geometry.getAttribute("position").array.set(p);
    this.moved(m);
    this.render();
  }

  // Mesh m's positions changed: its normals follow, both go to the GPU with the next frame.
  moved(m) {
    const g = m.geometry, pos = g.getAttribute("position"), nrm = g.getAttribute("normal");
    vertexNormals(pos.array, m.userData.faces, nrm.array);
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
      if (on) mat.color.setHex(0xffffff); else mat.color.setHex(partColor(this.descs[i].parts[m.material.indexOf(mat)].name, i));
    }
    this.render();
  }

  render() {
    if (this.hold) return;  // while a load sets the scene up: one first frame, not several
    const t0 = performance.now();
    this.renderer.render(this.scene, this.camera);
    this.renderMs = performance.now() - t0;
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
        vertexShader: `uniform vec2 uSize;
          varying vec3 vPos;
          void main() {
            vPos = position;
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
    this.renderer.setRenderTarget(rb.target);
    this.renderer.render(rb.scene, rb.camera);
    this.renderer.readRenderTargetPixels(rb.target, 0, 0, rb.W, rb.H, rb.buf);
    this.renderer.setRenderTarget(null);
    const out = new Float32Array(3 * V);
    for (let v = 0; v < V; v++) { out[3 * v] = rb.buf[4 * v]; out[3 * v + 1] = rb.buf[4 * v + 1]; out[3 * v + 2] = rb.buf[4 * v + 2]; }
    return out;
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
    const local = this.meshes[i].worldToLocal(hit.point.clone());
    let best = null, bestD = Infinity;
    for (const v of [hit.face.a, hit.face.b, hit.face.c]) {
      const d = this.meshes[i].getVertexPosition(v, new THREE.Vector3()).distanceTo(local);
      if (d < bestD) { bestD = d; best = v; }
    }
    return { vertex: best, point: this.meshes[i].getVertexPosition(best, new THREE.Vector3()) };
  }

  // The point under client (x, y) on the plane through `through` facing the camera.
  onViewPlane(x, y, through) {
    const r = this.canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((x - r.left) / r.width) * 2 - 1, -((y - r.top) / r.height) * 2 + 1);
    const ray = new THREE.Raycaster();
    ray.setFromCamera(ndc, this.camera);
    const normal = this.camera.getWorldDirection(new THREE.Vector3());
    const plane = new THREE.Plane().setFromNormalAndCoplanarPoint(normal, through);
    return ray.ray.intersectPlane(plane, new THREE.Vector3());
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
