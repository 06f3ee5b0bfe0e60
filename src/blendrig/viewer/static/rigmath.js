// The page's rig evaluation on the CPU. The derived weights of blendrig.evaluate.expand_weights,
// from the tables the server sends (blendrig.evaluate.inbetween_knots and the combinations'
// members, combination_knots, corrective_table): one weight per linear term (base targets,
// in-betweens, combinations, the combinations' own in-betweens, the pose correctives' sculpted
// poses weighted by their RBF cardinal functions, paper 001 §3.3 and §6.3); then the sum
// f = b0 + sum_j u_j d_j over those terms (Poser) and the posed mesh's normals. The page uploads
// one position and one normal buffer per change: a software renderer (SwiftShader) spent most
// of a frame summing 57-946 morph targets per vertex in the vertex shader.
// tests/viewer/test_session.py runs this file in Node against the library.

// Slider weights w (K numbers) -> derived weights (K_all numbers) of rig description `rig`.
export function expandWeights(rig, w, out) {
  const K = rig.K, nAll = rig.terms.length;
  out = out || new Float64Array(nAll);
  for (let k = 0; k < K; k++) out[k] = rig.muted[k] ? 0 : w[k];
  for (let j = K; j < nAll; j++) out[j] = 0;
  for (const tab of rig.inbetweens) {
    const x = out[tab.target], knots = tab.knots, terms = tab.terms;
    // the segment [knots[s-1], knots[s]] around x; beyond the first or last knot the end
    // segment goes on (linear extrapolation, paper 001 §3.2), as numpy's searchsorted + clip
    let s = 0;
    while (s < knots.length && knots[s] <= x) s++;
    s = Math.min(Math.max(s, 1), knots.length - 1);
    const lo = knots[s - 1], hi = knots[s], t = (x - lo) / (hi - lo);
    out[tab.target] = 0;
    if (terms[s - 1] >= 0) out[terms[s - 1]] += 1 - t;
    if (terms[s] >= 0) out[terms[s]] += t;
  }
  const base = rig.n_inbetweens === undefined ? K + (nAll - K - rig.combinations.length)
    : K + rig.n_inbetweens;
  rig.combinations.forEach((c, j) => {
    // paper 001 §3.3: a corrective's weight is the product (or the minimum) of its members'
    let v = c.product ? 1 : Infinity;
    for (const m of c.members) {
      const wm = rig.muted[m] ? 0 : w[m];
      v = c.product ? v * wm : Math.min(v, wm);
    }
    out[base + j] = v;
  });
  for (const tab of rig.combination_inbetweens || []) {
    // a combination's own in-betweens: its driving value through the knots {0, s_i, 1}
    const at = base + tab.combination, x = out[at], knots = tab.knots, terms = tab.terms;
    let s = 0;
    while (s < knots.length && knots[s] <= x) s++;
    s = Math.min(Math.max(s, 1), knots.length - 1);
    const t = (x - knots[s - 1]) / (knots[s] - knots[s - 1]);
    out[at] = 0;
    if (terms[s - 1] >= 0) out[terms[s - 1]] += 1 - t;
    if (terms[s] >= 0) out[terms[s]] += t;
  }
  for (const pc of rig.correctives || []) correctiveWeights(rig, pc, w, out);
  return out;
}

// Paper 001 §6.3, blendrig.rbf: kernel phi(q) of q = |x - p|^2 / width^2.
function rbfKernel(name, q) {
  switch (name) {
    case "gaussian": return Math.exp(-q);
    case "inverse_multiquadric": return 1 / Math.sqrt(1 + q);
    case "multiquadric": return Math.sqrt(1 + q);
    case "thin_plate": return q > 0 ? 0.5 * q * Math.log(q) : 0;
    case "cubic": return q * Math.sqrt(q);
    default: throw new Error(`unknown RBF kernel ${name}`);
  }
}

// A pose corrective's derived weights: its sculpted poses' cardinal functions at the driver
// weights x, b(x) @ cardinal with b(x) = [phi(|x - p|/width) per pose (, 1, x)].
function correctiveWeights(rig, pc, w, out) {
  const d = pc.drivers.length, x = pc.drivers.map((m) => (rig.muted[m] ? 0 : w[m]));
  const b = pc.poses.map((p) => {
    let q = 0;
    for (let i = 0; i < d; i++) q += (x[i] - p[i]) ** 2;
    return rbfKernel(pc.kernel, q / (pc.width * pc.width));
  });
  if (pc.affine) b.push(1, ...x);
  const n = pc.cardinal.length ? pc.cardinal[0].length : 0;
  for (let j = 0; j < n; j++) {
    let v = 0;
    for (let s = 0; s < b.length; s++) v += b[s] * pc.cardinal[s][j];
    out[pc.start + j] = v;
  }
}

// rig.drive: the driven targets' sliders of weights w (K numbers, changed in place) set by
// their drivers from the given weights (w = bias + sum c_k w_k + sum c_ab w_a w_b, clipped to
// the target's slider limits); every driver reads the weights as given, not another's output.
export function driveWeights(rig, w) {
  const ds = rig.drivers || [];
  if (!ds.length) return w;
  const given = Float64Array.from(w);
  for (const d of ds) {
    let v = d.bias;
    for (const [k, c] of d.linear) v += c * given[k];
    for (const [a, b, c] of d.products) v += c * given[a] * given[b];
    const [lo, hi] = rig.limits[d.target];
    w[d.target] = Math.min(Math.max(v, lo), hi);
  }
  return w;
}

// A compare rig's slider weights from the main rig's: bias + w @ matrix (the linear part of
// blendrig.map_to_rig, computed by the server).
export function mapWeights(map, w, out) {
  const n = map.bias.length;
  out = out || new Float64Array(n);
  for (let j = 0; j < n; j++) out[j] = map.bias[j];
  for (let k = 0; k < map.matrix.length; k++) {
    const wk = w[k];
    if (wk === 0) continue;
    const row = map.matrix[k];
    for (let j = 0; j < n; j++) out[j] += wk * row[j];
  }
  return out;
}

// Positions of one rig posed on the CPU, f = b0 + sum_j u_j d_j (blendrig.evaluate's sum over
// the linear terms), kept in float64 and changed by the terms whose derived weight changed: a
// slider costs one term's deltas (3 multiply-adds per vertex it moves), not every term's. When as many terms change as are
// non-zero (playback, reset) the sum starts again from the neutral, which also drops the
// rounding that updates leave behind (float64: ~1e-16 of the shape per update).
export class Poser {
  // neutral: Float32Array (3V); n terms' deltas, as the server sends them (session.py):
  // { deltas } Float32Array (n * 3V) term after term, or each term's moved vertices
  // { starts } Uint32Array (n + 1) into { ids } Uint32Array and { values } Float32Array (3 each)
  // skin (optional): a hybrid rig's joints (session.skin_table), posed after the sum when
  // set() is given the slider weights
  constructor(neutral, { deltas = null, starts = null, ids = null, values = null }, n, skin = null) {
    this.neutral = neutral;
    Object.assign(this, { deltas, starts, ids, values, n, skin });
    if (skin) {
      this.skinned = new Uint8Array(neutral.length / 3);
      for (const v of skin.vertices) this.skinned[v] = 1;
    }
    this.sum = Float64Array.from(neutral);
    this.u = new Float64Array(n);
  }

  // sum += w * (term j's deltas)
  add(j, w) {
    const f = this.sum;
    if (this.deltas) {
      const D = this.deltas, N = this.neutral.length;
      for (let i = 0, o = j * N; i < N; i++) f[i] += w * D[o + i];
      return;
    }
    const ids = this.ids, X = this.values;
    for (let e = this.starts[j], end = this.starts[j + 1]; e < end; e++) {
      const v = 3 * ids[e], o = 3 * e;
      f[v] += w * X[o]; f[v + 1] += w * X[o + 1]; f[v + 2] += w * X[o + 2];
    }
  }

  // Pose with derived weights u (n numbers): the positions into `out` (Float32Array 3V).
  // Returns how many vertices moved (0, and nothing written, when no weight changed); their
  // ids are this.moved[0 .. count) (what the normals and a partial redraw start from).
  // With a skin, `w` (the K slider weights) and `muted` turn its joints (skinPose).
  set(u, out, w = null, muted = null) {
    const n = this.n, N = this.neutral.length, cur = this.u, f = this.sum;
    let changed = 0, nonzero = 0;
    for (let j = 0; j < n; j++) {
      if (!(u[j] === cur[j])) changed++;  // NaN counts as a change
      if (u[j] !== 0) nonzero++;
    }
    if (!changed) return 0;
    const restart = changed >= nonzero;
    if (restart) f.set(this.neutral);
    for (let j = 0; j < n; j++) {
      const w = restart ? u[j] : u[j] - cur[j];
      cur[j] = u[j];
      if (w !== 0) this.add(j, w);
    }
    const moved = this.moved || (this.moved = new Uint32Array(N / 3));
    let count = 0;
    const skin = this.skin && w ? this.skin : null, skinned = skin ? this.skinned : null;
    for (let i = 0, v = 0; i < N; i += 3, v++) {
      if (skinned && skinned[v]) continue;  // posed below, after the sum
      const x = Math.fround(f[i]), y = Math.fround(f[i + 1]), z = Math.fround(f[i + 2]);
      if (x !== out[i] || y !== out[i + 1] || z !== out[i + 2]) {  // NaN: moved
        out[i] = x; out[i + 1] = y; out[i + 2] = z;
        moved[count++] = v;
      }
    }
    if (skin) count = skinPose(skin, jointMotions(skin, w, muted), f, out, moved, count);
    this.count = count;
    return count;
  }
}

// Area-weighted vertex normals of triangles `faces` (Uint32Array 3M) at positions `pos`
// (Float32Array 3V) into `out` (Float32Array 3V), as three's computeVertexNormals makes them
// (the same orientation), in one pass over the faces.
export function vertexNormals(pos, faces, out) {
  out.fill(0);
  for (let f = 0; f < faces.length; f += 3) {
    const a = 3 * faces[f], b = 3 * faces[f + 1], c = 3 * faces[f + 2];
    const ux = pos[b] - pos[a], uy = pos[b + 1] - pos[a + 1], uz = pos[b + 2] - pos[a + 2];
    const vx = pos[c] - pos[a], vy = pos[c + 1] - pos[a + 1], vz = pos[c + 2] - pos[a + 2];
    const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
    out[a] += nx; out[a + 1] += ny; out[a + 2] += nz;
    out[b] += nx; out[b + 1] += ny; out[b + 2] += nz;
    out[c] += nx; out[c + 1] += ny; out[c + 2] += nz;
  }
  for (let i = 0; i < out.length; i += 3) {
    const x = out[i], y = out[i + 1], z = out[i + 2], l = Math.sqrt(x * x + y * y + z * z);
    if (l > 0) { out[i] = x / l; out[i + 1] = y / l; out[i + 2] = z / l; }
  }
  return out;
}

// Vertex normals kept up to date as vertices move: the face normals (area-weighted, as
// vertexNormals) of the faces around the moved vertices made again, then the normals of those
// faces' vertices summed again from their faces, in face order. A full pass (all()) runs the same
// code over every face and vertex, so an update gives exactly the normals a full pass would.
export class Normals {
  constructor(faces, V) {
    this.faces = faces;
    this.V = V;
    const M = faces.length / 3;
    this.faceN = new Float32Array(3 * M);
    // vertex -> its faces (CSR, face order)
    const starts = new Uint32Array(V + 1);
    for (let i = 0; i < faces.length; i++) starts[faces[i] + 1]++;
    for (let v = 0; v < V; v++) starts[v + 1] += starts[v];
    const at = starts.slice(0, V), list = new Uint32Array(faces.length);
    for (let i = 0; i < faces.length; i++) list[at[faces[i]]++] = (i / 3) | 0;
    this.starts = starts;
    this.list = list;
    this.stamp = new Uint32Array(Math.max(M, V));
    this.epoch = 0;
    this.faceIds = new Uint32Array(M);
    this.vertexIds = new Uint32Array(V);
    this.nFaces = 0;
    this.nVertices = 0;
  }

  face(f, pos) {
    const F = this.faces, out = this.faceN;
    const a = 3 * F[3 * f], b = 3 * F[3 * f + 1], c = 3 * F[3 * f + 2];
    const ux = pos[b] - pos[a], uy = pos[b + 1] - pos[a + 1], uz = pos[b + 2] - pos[a + 2];
    const vx = pos[c] - pos[a], vy = pos[c + 1] - pos[a + 1], vz = pos[c + 2] - pos[a + 2];
    out[3 * f] = uy * vz - uz * vy; out[3 * f + 1] = uz * vx - ux * vz; out[3 * f + 2] = ux * vy - uy * vx;
  }

  vertex(v, out) {
    const N = this.faceN, L = this.list;
    let x = 0, y = 0, z = 0;
    for (let e = this.starts[v], end = this.starts[v + 1]; e < end; e++) {
      const f = 3 * L[e];
      x += N[f]; y += N[f + 1]; z += N[f + 2];
    }
    const l = Math.sqrt(x * x + y * y + z * z), i = 3 * v;
    if (l > 0) { out[i] = x / l; out[i + 1] = y / l; out[i + 2] = z / l; } else { out[i] = 0; out[i + 1] = 0; out[i + 2] = 0; }
  }

  // Every normal of positions `pos` (Float32Array 3V) into `out` (Float32Array 3V).
  all(pos, out) {
    const M = this.faceN.length / 3;
    for (let f = 0; f < M; f++) this.face(f, pos);
    for (let v = 0; v < this.V; v++) this.vertex(v, out);
    this.nFaces = M; this.nVertices = this.V;
    return out;
  }

  // The normals after vertices moved[0 .. count) moved to `pos`. Afterwards faceIds[0 ..
  // nFaces) are the faces whose normal changed, vertexIds[0 .. nVertices) the vertices whose
  // normal was made again (the moved ones and their neighbours).
  update(pos, moved, count, out) {
    if (count > this.V / 3) return this.all(pos, out);  // most of the mesh: one plain pass
    const S = this.starts, L = this.list, F = this.faces, stamp = this.stamp;
    let e1 = ++this.epoch, nf = 0, nv = 0;
    if (e1 >= 0xfffffff0) { stamp.fill(0); this.epoch = e1 = 1; }
    for (let i = 0; i < count; i++) {
      const v = moved[i];
      for (let e = S[v], end = S[v + 1]; e < end; e++) {
        const f = L[e];
        if (stamp[f] !== e1) { stamp[f] = e1; this.faceIds[nf++] = f; this.face(f, pos); }
      }
    }
    // the vertices of those faces (a second stamp: the face marks are not needed any more)
    const e2 = ++this.epoch;
    for (let i = 0; i < nf; i++) {
      for (let c = 0; c < 3; c++) {
        const v = F[3 * this.faceIds[i] + c];
        if (stamp[v] !== e2) { stamp[v] = e2; this.vertexIds[nv++] = v; this.vertex(v, out); }
      }
    }
    this.nFaces = nf; this.nVertices = nv;
    return out;
  }
}

// Hybrid rigs (paper 001 §3.4; blendrig.skinning): joints whose angle a target's slider
// weight drives, piecewise linear over knots (degrees at each, the end segments extended),
// posed by linear blend skinning after the blendshapes (glTF's order):
// f = q + sum_j s_j (A_j q - q), A_j = A_parent ∘ (a turn about the joint's axis through its
// pivot). `skin` is the server's table (session.skin_table); w the K slider weights.
// Returns one motion per joint: R (9 numbers, row-major) and t (3).
export function jointMotions(skin, w, muted) {
  const out = [];
  for (const j of skin.joints) {
    const x = muted && muted[j.target] ? 0 : w[j.target], k = j.knots, d = j.degrees;
    let s = 0;
    while (s < k.length && k[s] <= x) s++;
    s = Math.min(Math.max(s, 1), k.length - 1);
    const deg = d[s - 1] + (d[s] - d[s - 1]) * (x - k[s - 1]) / (k[s] - k[s - 1]);
    const th = deg * Math.PI / 180, c = Math.cos(th), sn = Math.sin(th), C = 1 - c;
    const [ax, ay, az] = j.axis, [px, py, pz] = j.pivot;
    const R = [c + ax * ax * C, ax * ay * C - az * sn, ax * az * C + ay * sn,
      ay * ax * C + az * sn, c + ay * ay * C, ay * az * C - ax * sn,
      az * ax * C - ay * sn, az * ay * C + ax * sn, c + az * az * C];
    let t = [px - (R[0] * px + R[1] * py + R[2] * pz), py - (R[3] * px + R[4] * py + R[5] * pz),
      pz - (R[6] * px + R[7] * py + R[8] * pz)];
    let Rm = R;
    if (j.parent >= 0) {  // after the parent's motion
      const P = out[j.parent].R, tp = out[j.parent].t;
      Rm = new Array(9);
      for (let r = 0; r < 3; r++) for (let q = 0; q < 3; q++)
        Rm[3 * r + q] = P[3 * r] * R[q] + P[3 * r + 1] * R[3 + q] + P[3 * r + 2] * R[6 + q];
      t = [0, 1, 2].map((r) => P[3 * r] * t[0] + P[3 * r + 1] * t[1] + P[3 * r + 2] * t[2] + tp[r]);
    }
    out.push({ R: Rm, t });
  }
  return out;
}

// The skinned vertices of positions `f` (3V numbers, the blendshape pose) written into `out`
// (float32 rounding, as Poser writes): vertices skin.vertices with skin.weights (J per vertex).
// Returns the rows changed in `out` into `moved` (from `count`), and the new count.
export function skinPose(skin, motions, f, out, moved, count, seen) {
  const J = skin.joints.length, ids = skin.vertices, S = skin.weights;
  for (let e = 0; e < ids.length; e++) {
    const v = ids[e], i = 3 * v, qx = f[i], qy = f[i + 1], qz = f[i + 2];
    let x = qx, y = qy, z = qz;
    for (let j = 0; j < J; j++) {
      const s = S[e * J + j];
      if (s === 0) continue;
      const { R, t } = motions[j];
      x += s * (R[0] * qx + R[1] * qy + R[2] * qz + t[0] - qx);
      y += s * (R[3] * qx + R[4] * qy + R[5] * qz + t[1] - qy);
      z += s * (R[6] * qx + R[7] * qy + R[8] * qz + t[2] - qz);
    }
    x = Math.fround(x); y = Math.fround(y); z = Math.fround(z);
    if (x !== out[i] || y !== out[i + 1] || z !== out[i + 2]) {
      out[i] = x; out[i + 1] = y; out[i + 2] = z;
      if (moved && !(seen && seen[v])) moved[count++] = v;
    }
  }
  return count;
}
