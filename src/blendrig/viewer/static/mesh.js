// The three.js mesh of one rig: its parts (one material each), the CPU pose (rigmath.js Poser,
// Normals) or three's morph targets, and the same buffers with a subset of the faces for a
// partial redraw (partial.js).
import * as THREE from "./vendor/three.bundle.js";
import { Normals, Poser } from "./rigmath.js";

const PART_COLORS = [
  [/eye|pupil|iris|cornea/i, 0xf4f1ea], [/teeth|tooth/i, 0xf2ecd8],
  [/tongue|gum|mouth/i, 0xc9787a], [/lash|brow|hair/i, 0x3b2f2a],
];
export const SKIN = [0xe0b9a3, 0x9fc0d8, 0xb8d89f, 0xd8c59f];  // the main rig, then compare rigs
export function partColor(name, index) {
  for (const [re, c] of PART_COLORS) if (re.test(name)) return c;
  return SKIN[index % SKIN.length];
}

function view(buf, [offset, size, type]) {
  return type === "uint32" ? new Uint32Array(buf, offset, size) : new Float32Array(buf, offset, size);
}

// The surface material of part colour `color`: Lambert where the renderer is software (its
// shader compiles and shades several times faster there than three's physically based one).
export function surface(color, software) {
  return software ? new THREE.MeshLambertMaterial({ color, side: THREE.DoubleSide })
    : new THREE.MeshStandardMaterial({ color, roughness: 0.62, metalness: 0.0, side: THREE.DoubleSide });
}

// The mesh of rig description `desc` from its binary data `buf` (ArrayBuffer), at the neutral.
// gpuMorph: its terms as three's morph targets (the GPU sums the positions, the influences are
// the derived weights); else the page sums them (Poser) into the position buffer. Either way
// the normals come from the pose summed on the CPU (a morphed mesh has no exact GPU normals).
// textureUrl(k): the address of the rig's texture k (a part's base colour image), loaded in the
// background; onTexture() runs when one has arrived (the page draws again).
export function buildMesh(desc, buf, index, { software = false, gpuMorph = false, textureUrl = null, onTexture = null } = {}) {
  const L = desc.layout, V = desc.V, n = desc.terms.length;
  const neutral = view(buf, L.neutral), faces = view(buf, L.faces);
  const uv = L.uv && textureUrl ? view(buf, L.uv) : null;
  const g = new THREE.BufferGeometry(), normals = new Normals(faces, V);
  const pos = new THREE.BufferAttribute(new Float32Array(neutral), 3).setUsage(THREE.DynamicDrawUsage);
  g.setAttribute("position", pos);
  g.setAttribute("normal", new THREE.BufferAttribute(normals.all(pos.array, new Float32Array(3 * V)), 3)
    .setUsage(THREE.DynamicDrawUsage));
  g.setIndex(new THREE.BufferAttribute(faces, 1));
  if (uv) g.setAttribute("uv", new THREE.BufferAttribute(uv, 2));
  const images = new Map();  // texture k -> its THREE.Texture (parts may share one)
  const materials = desc.parts.map((p, i) => {
    g.addGroup(p.faces[0] * 3, (p.faces[1] - p.faces[0]) * 3, i);
    const textured = uv && p.texture >= 0;
    // a textured part: the image times the material's base colour factor (linear RGB)
    const mat = surface(textured ? new THREE.Color().setRGB(...p.color) : partColor(p.name, index), software);
    mat.userData.baseColor = mat.color.getHex();  // what a heat map hands back
    if (textured) mat.map = texture(images, p.texture, textureUrl, onTexture);
    return mat;
  });
  const mesh = new THREE.Mesh(g, materials);
  mesh.frustumCulled = false;  // poses move vertices beyond the neutral's bounds
  mesh.name = desc.label;
  // a captured sequence has no terms: its positions come frame by frame (setPositions)
  const terms = L.deltas ? { deltas: view(buf, L.deltas) }
    : { starts: view(buf, L.delta_starts), ids: view(buf, L.delta_ids), values: view(buf, L.delta_values) };
  const gpu = gpuMorph && n > 0 && !desc.skin;  // a hybrid rig's skin is posed on the CPU
  if (gpu) {
    const dense = terms.deltas || denseDeltas(terms, n, 3 * V);
    g.morphAttributes.position = [];
    for (let j = 0; j < n; j++) g.morphAttributes.position.push(new THREE.BufferAttribute(dense.subarray(3 * V * j, 3 * V * (j + 1)), 3));
    g.morphTargetsRelative = true;  // the library's delta form: f = b0 + sum_j u_j d_j
    mesh.updateMorphTargets();
  }
  mesh.userData = { faces, normals, gpu, cpuPos: gpu ? new Float32Array(neutral) : null,
    poser: n > 0 ? new Poser(neutral, terms, n, desc.skin || null) : null,
    screen: new Float32Array(2 * V), screenOK: false, moved: new Uint8Array(V), movedIds: new Uint32Array(V), nMoved: 0 };
  // the same buffers drawn with a subset of the faces: a partial redraw (Stage.renderPose)
  const sub = new THREE.BufferGeometry();
  sub.attributes = g.attributes;  // shared: a heat map's colours come along
  sub.setIndex(new THREE.BufferAttribute(new Uint32Array(faces.length), 1).setUsage(THREE.DynamicDrawUsage));
  const part = new THREE.Mesh(sub, materials);
  part.frustumCulled = false;
  part.visible = false;
  mesh.userData.part = part;
  return mesh;
}

// Texture k, loaded once (kept in `images`) from url(k) in the background; onLoad() when it has
// arrived. glTF's base colour images are sRGB; the coordinates come with v up (flipY).
function texture(images, k, url, onLoad) {
  if (!images.has(k)) {
    const t = new THREE.TextureLoader().load(url(k), () => onLoad && onLoad());
    t.colorSpace = THREE.SRGBColorSpace;
    images.set(k, t);
  }
  return images.get(k);
}

// Each term's deltas (3V floats) one after another from the sparse layout (ids and values).
function denseDeltas({ starts, ids, values }, n, N) {
  const out = new Float32Array(n * N);
  for (let j = 0; j < n; j++) {
    for (let e = starts[j]; e < starts[j + 1]; e++) {
      const o = j * N + 3 * ids[e];
      out[o] = values[3 * e]; out[o + 1] = values[3 * e + 1]; out[o + 2] = values[3 * e + 2];
    }
  }
  return out;
}

// Whether n terms fit three's morph-target shader here: one uniform (a vec4 slot) per
// influence beside the material's own uniforms.
export function morphFits(renderer, n) {
  const gl = renderer.getContext();
  return n > 0 && n + 128 <= gl.getParameter(gl.MAX_VERTEX_UNIFORM_VECTORS);
}

// The file's other meshes of rig description `desc` (a glb's eyes and teeth: no targets, drawn
// still where the file places them, in the rig's frame) from their bytes `buf`: one group, its
// meshes coloured by their material's base colour, else by their name like the rig's parts.
// textureUrl(k) / onTexture: as buildMesh's, for the other meshes' own images.
export function buildProps(desc, buf, index, software, { textureUrl = null, onTexture = null } = {}) {
  const group = new THREE.Group();
  group.name = `${desc.label} · other meshes`;
  const images = new Map();
  for (const p of desc.props) {
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(view(buf, p.layout.positions), 3));
    g.setAttribute("normal", new THREE.BufferAttribute(view(buf, p.layout.normals), 3));
    g.setIndex(new THREE.BufferAttribute(view(buf, p.layout.faces), 1));
    const textured = textureUrl && p.layout.uv && p.texture >= 0;
    if (textured) g.setAttribute("uv", new THREE.BufferAttribute(view(buf, p.layout.uv), 2));
    const color = p.color ? new THREE.Color().setRGB(...p.color) : textured ? 0xffffff : partColor(p.name, index);
    const mat = surface(color, software);
    if (textured) mat.map = texture(images, p.texture, textureUrl, onTexture);
    const m = new THREE.Mesh(g, mat);
    m.name = p.name;
    group.add(m);
  }
  return group;
}
