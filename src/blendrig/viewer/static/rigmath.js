// The derived weights of blendrig.evaluate.expand_weights, from the tables the server sends
// (blendrig.evaluate.inbetween_knots and the combinations' members): one influence per linear
// term (base targets, in-betweens, combinations), so three.js's morph-target sum on the GPU is
// the library's evaluation. tests/viewer/test_rigmath.py checks this file against the library.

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
