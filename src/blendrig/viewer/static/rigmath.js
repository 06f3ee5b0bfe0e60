// The page's rig evaluation on the CPU. The derived weights of blendrig.evaluate.expand_weights,
// from the tables the server sends (blendrig.evaluate.inbetween_knots and the combinations'
// members): one weight per linear term (base targets, in-betweens, combinations); then the sum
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
  const base = K + (nAll - K - rig.combinations.length);
  rig.combinations.forEach((c, j) => {
    // paper 001 §3.3: a corrective's weight is the product (or the minimum) of its members'
    let v = c.product ? 1 : Infinity;
    for (const m of c.members) {
      const wm = rig.muted[m] ? 0 : w[m];
      v = c.product ? v * wm : Math.min(v, wm);
    }
    out[base + j] = v;
  });
  return out;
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
  constructor(neutral, { deltas = null, starts = null, ids = null, values = null }, n) {
    this.neutral = neutral;
    Object.assign(this, { deltas, starts, ids, values, n });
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
  // Returns false (and writes nothing) when no weight changed.
  set(u, out) {
    const n = this.n, N = this.neutral.length, cur = this.u, f = this.sum;
    let changed = 0, nonzero = 0;
    for (let j = 0; j < n; j++) {
      if (!(u[j] === cur[j])) changed++;  // NaN counts as a change
      if (u[j] !== 0) nonzero++;
    }
    if (!changed) return false;
    const restart = changed >= nonzero;
    if (restart) f.set(this.neutral);
    for (let j = 0; j < n; j++) {
      const w = restart ? u[j] : u[j] - cur[j];
      cur[j] = u[j];
      if (w !== 0) this.add(j, w);
    }
    for (let i = 0; i < N; i++) out[i] = f[i];
    return true;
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
