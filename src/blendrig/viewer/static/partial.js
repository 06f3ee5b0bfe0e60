// The partial redraw of a software renderer (scene.js Stage.renderPose): which rectangle of the
// picture a pose change touches and which faces overlap it. Drawn with the scissor on that
// rectangle (the rest of the picture kept: preserveDrawingBuffer), the faces overlapping it give
// the same pixels there as drawing every face: a face wholly outside adds nothing inside.
import * as THREE from "./vendor/three.bundle.js";

// A partial redraw covers at most this share of the picture (else the whole frame is drawn).
const PARTIAL_UP_TO = 0.7;

// attribute `a` (item size 3) of vertices ids[0 .. n) goes to the GPU: one range, first to last
export function addRange(a, ids, n) {
  let lo = Infinity, hi = -1;
  for (let i = 0; i < n; i++) { const v = ids[i]; if (v < lo) lo = v; if (v > hi) hi = v; }
  if (hi >= lo) a.addUpdateRange(3 * lo, 3 * (hi - lo + 1));
}

// Screen position (drawing-buffer pixels, y up as GL's) of every vertex of mesh m as drawn now
// into m.userData.screen; false where a vertex is behind the camera (then nothing is partial).
export function projectAll(m, camera, canvas) {
  const u = m.userData, p = m.geometry.getAttribute("position").array, out = u.screen;
  const e = mvp(m, camera), W = canvas.width / 2, H = canvas.height / 2;
  for (let i = 0, j = 0; i < p.length; i += 3, j += 2) {
    const x = p[i], y = p[i + 1], z = p[i + 2];
    const w = e[3] * x + e[7] * y + e[11] * z + e[15];
    if (!(w > 1e-9)) return false;
    out[j] = ((e[0] * x + e[4] * y + e[8] * z + e[12]) / w + 1) * W;
    out[j + 1] = ((e[1] * x + e[5] * y + e[9] * z + e[13]) / w + 1) * H;
  }
  return true;
}

function mvp(m, camera) {
  m.updateMatrixWorld();
  return new THREE.Matrix4().multiplyMatrices(camera.projectionMatrix, camera.matrixWorldInverse)
    .multiply(m.matrixWorld).elements;
}

// What a partial redraw draws after the vertices of each mesh in userData.movedIds moved:
// { rect: [x0, y0, x1, y1] drawing-buffer pixels, faces }, each mesh's part geometry holding
// the faces that overlap rect; { empty: true } when nothing moved far enough to be seen; null
// when the whole frame must be drawn (nothing on screen yet, a vertex behind the camera, most
// of the picture changed, the whole mesh moved).
export function planPartial(meshes, camera, canvas, tol) {
  const Wpx = canvas.width, Hpx = canvas.height;
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity, any = false;
  const margin = 1.5 + 2 * tol;  // rasterization rounding, and what waits under tol
  for (const m of meshes) {
    const u = m.userData;
    if (!u.screenOK || u.allMoved) return null;
    if (!u.nMoved) continue;
    const p = m.geometry.getAttribute("position").array, scr = u.screen, e = mvp(m, camera);
    const W = Wpx / 2, H = Hpx / 2, S = u.normals.starts, L = u.normals.list, F = u.faces;
    const stamp = u.normals.stamp, seen = ++u.normals.epoch;
    // the vertices that moved far enough (their new screen place replaces the drawn one), and
    // the faces around them: those faces changed shape
    const ring = u.normals.faceIds;  // scratch: the faces to bound
    let nf = 0;
    for (let i = 0; i < u.nMoved; i++) {
      const v = u.movedIds[i], k = 3 * v;
      u.moved[v] = 0;
      const x = p[k], y = p[k + 1], z = p[k + 2];
      const w = e[3] * x + e[7] * y + e[11] * z + e[15];
      if (!(w > 1e-9)) return null;
      const sx = ((e[0] * x + e[4] * y + e[8] * z + e[12]) / w + 1) * W;
      const sy = ((e[1] * x + e[5] * y + e[9] * z + e[13]) / w + 1) * H;
      if (Math.abs(sx - scr[2 * v]) <= tol && Math.abs(sy - scr[2 * v + 1]) <= tol) continue;
      // the old place
      if (scr[2 * v] < x0) x0 = scr[2 * v]; if (scr[2 * v] > x1) x1 = scr[2 * v];
      if (scr[2 * v + 1] < y0) y0 = scr[2 * v + 1]; if (scr[2 * v + 1] > y1) y1 = scr[2 * v + 1];
      scr[2 * v] = sx; scr[2 * v + 1] = sy;
      for (let q = S[v], end = S[v + 1]; q < end; q++) {
        const f = L[q];
        if (stamp[f] !== seen) { stamp[f] = seen; ring[nf++] = f; }
      }
      any = true;
    }
    u.nMoved = 0;
    // their vertices' normals changed, and so the shading of every face around those: bound
    // the faces around the vertices of the moved faces (two rings), at the new places
    const seenV = ++u.normals.epoch;
    for (let i = 0, n1 = nf; i < n1; i++) {
      for (let c = 0; c < 3; c++) {
        const v = F[3 * ring[i] + c];
        if (stamp[v] === seenV) continue;
        stamp[v] = seenV;
        for (let q = S[v], end = S[v + 1]; q < end; q++) {
          const f = L[q];
          const a = 2 * F[3 * f], b = 2 * F[3 * f + 1], d = 2 * F[3 * f + 2];
          x0 = Math.min(x0, scr[a], scr[b], scr[d]); x1 = Math.max(x1, scr[a], scr[b], scr[d]);
          y0 = Math.min(y0, scr[a + 1], scr[b + 1], scr[d + 1]); y1 = Math.max(y1, scr[a + 1], scr[b + 1], scr[d + 1]);
        }
      }
    }
  }
  if (!any) return { empty: true };
  x0 = Math.max(0, Math.floor(x0 - margin)); y0 = Math.max(0, Math.floor(y0 - margin));
  x1 = Math.min(Wpx, Math.ceil(x1 + margin)); y1 = Math.min(Hpx, Math.ceil(y1 + margin));
  if (x1 <= x0 || y1 <= y0) return { empty: true };
  if ((x1 - x0) * (y1 - y0) > PARTIAL_UP_TO * Wpx * Hpx) return null;
  // every mesh's faces that overlap the rectangle (a face partly inside is clipped by the scissor)
  let faces = 0;
  const lo0 = x0 - margin, lo1 = y0 - margin, hi0 = x1 + margin, hi1 = y1 + margin;
  for (const m of meshes) {
    const u = m.userData, scr = u.screen, F = u.faces, sub = u.part.geometry, I = sub.index.array;
    sub.clearGroups();
    let n = 0;
    m.userData.part.matrixAutoUpdate = false;
    m.userData.part.matrix.copy(m.matrix);
    m.userData.part.matrixWorldNeedsUpdate = true;
    for (const g of m.geometry.groups) {
      const start = n;
      for (let t = g.start, end = g.start + g.count; t < end; t += 3) {
        const a = 2 * F[t], b = 2 * F[t + 1], c = 2 * F[t + 2];
        const ax = scr[a], bx = scr[b], cx = scr[c];
        if ((ax < lo0 && bx < lo0 && cx < lo0) || (ax > hi0 && bx > hi0 && cx > hi0)) continue;
        const ay = scr[a + 1], by = scr[b + 1], cy = scr[c + 1];
        if ((ay < lo1 && by < lo1 && cy < lo1) || (ay > hi1 && by > hi1 && cy > hi1)) continue;
        I[n++] = F[t]; I[n++] = F[t + 1]; I[n++] = F[t + 2];
      }
      if (n > start) sub.addGroup(start, n - start, g.materialIndex);
    }
    sub.setDrawRange(0, n);
    sub.index.clearUpdateRanges();
    if (n) { sub.index.addUpdateRange(0, n); sub.index.needsUpdate = true; }
    faces += n / 3;
  }
  return { rect: [x0, y0, x1, y1], faces };
}

