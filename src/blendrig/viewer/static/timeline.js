// Playback of a weight sequence: play / pause, scrubbing, speed, loop, and the curves of the
// selected targets under the timeline with the play head.
// A live take keeps at most this many weights (frames times targets) in the page.
const LIVE_FLOATS = 16 << 20;

export class Timeline {
  constructor(root, onFrame) {
    this.root = root;
    this.onFrame = onFrame;
    this.play = root.querySelector("#play");
    this.scrub = root.querySelector("#scrub");
    this.speed = root.querySelector("#speed");
    this.loop = root.querySelector("#loop");
    this.label = root.querySelector("#time");
    this.canvas = root.querySelector("#curves");
    this.playing = false;
    this.frame = 0;
    this.selected = new Set();
    this.live = false;    // a live stream: frames arrive at the end (append)
    this.follow = false;  // ... and the play head stays on the newest one
    this.play.addEventListener("click", () => {
      if (this.live) { this.follow = !this.follow; this.play.textContent = this.follow ? "❚❚" : "▶"; if (this.follow && this.T) this.show(this.T - 1); return; }
      if (this.playing) this.pause(); else this.start();
    });
    this.scrub.addEventListener("input", () => { this.pause(); this.follow = false; if (this.live) this.play.textContent = "▶"; this.show(+this.scrub.value); });
  }

  setData(info, weights, K, names, heads = null) {
    this.times = info.times;
    this.T = info.frames;
    this.K = K;
    this.W = weights;
    this.H = heads;  // a live take's head angles (yaw, pitch, roll per frame; NaN: none), or null
    this.names = names;
    this.scrub.max = Math.max(this.T - 1, 0);
    this.root.hidden = false;
    if (!this.selected.size && weights && this.T) {
      // the three targets that move the most, until the user ticks others
      const range = [];
      for (let k = 0; k < K; k++) {
        let lo = Infinity, hi = -Infinity;
        for (let t = 0; t < this.T; t++) { const v = weights[t * K + k]; lo = Math.min(lo, v); hi = Math.max(hi, v); }
        range.push([hi - lo, k]);
      }
      range.sort((a, b) => b[0] - a[0]).slice(0, 3).forEach(([, k]) => this.selected.add(k));
    }
    // the pose stays as it is until the user plays or scrubs
    this.frame = Math.max(Math.min(this.frame, this.T - 1), 0);
    this.scrub.value = this.frame;
    this.label.textContent = this.T ? `${this.times[this.frame].toFixed(2)} s · frame ${this.frame + 1}/${this.T}` : "";
    this.draw();
  }

  // Follow a live stream of K-weight frames (no frames yet).
  startLive(K, names) {
    this.setData({ times: [], frames: 0 }, new Float32Array(64 * K), K, names, new Float32Array(64 * 3).fill(NaN));
    this.live = true;
    this.follow = true;
    this.play.textContent = "❚❚";
  }

  // The live take so far (the server's backlog): times (T,), weights (T * K), target names.
  // The play head stays on the newest frame while it follows, else where the user left it.
  setLive(times, weights, K, names, heads = null) {
    const T = times.length;
    const W = new Float32Array(Math.max(Math.min(Math.max(64, 2 * T) * K, LIVE_FLOATS + K), T * K));
    W.set(weights);
    const H = new Float32Array(3 * (W.length / K)).fill(NaN);
    if (heads) H.set(heads.subarray(0, 3 * T));
    this.setData({ times: Array.from(times), frames: T }, W, K, names, H);
    this.live = true;
    if (this.follow && T) this.show(T - 1);
  }

  // A live frame at the end: time t (s), slider weights w (K numbers). The play head follows
  // it unless the user scrubbed back (play follows again). At most LIVE_FLOATS are kept: past
  // that the oldest half of the take goes.
  append(t, w, head = null) {
    const K = this.K;
    if ((this.T + 1) * K > LIVE_FLOATS) {
      const drop = this.T >> 1;
      this.W.copyWithin(0, drop * K, this.T * K);
      this.H.copyWithin(0, drop * 3, this.T * 3);
      this.times.splice(0, drop);
      this.T -= drop;
      this.frame = Math.max(this.frame - drop, 0);
    }
    if (this.W.length < (this.T + 1) * K) {
      const grown = new Float32Array(Math.min(2 * this.W.length, LIVE_FLOATS + K));
      grown.set(this.W.subarray(0, this.T * K));
      this.W = grown;
      const H = new Float32Array(3 * (grown.length / K)).fill(NaN);
      H.set(this.H.subarray(0, 3 * this.T));
      this.H = H;
    }
    this.W.set(w, this.T * K);
    if (head) this.H.set(head, 3 * this.T); else this.H.fill(NaN, 3 * this.T, 3 * this.T + 3);
    this.times.push(t);
    this.T++;
    this.scrub.max = this.T - 1;
    if (this.follow) this.show(this.T - 1);
    else this.label.textContent = `${this.times[this.frame].toFixed(2)} s · frame ${this.frame + 1}/${this.T} (live: play follows)`;
  }

  select(k, on) {
    if (on) this.selected.add(k); else this.selected.delete(k);
    this.draw();
  }

  // the slider weights of frame t, or null when the timeline only steps through captured frames
  row(t) { return this.W ? this.W.subarray(t * this.K, (t + 1) * this.K) : null; }

  // a live frame's head angles [yaw, pitch, roll] (radians), or null where it had none
  head(t) {
    if (!this.H || !(t >= 0 && t < this.T) || Number.isNaN(this.H[3 * t])) return null;
    return this.H.subarray(3 * t, 3 * t + 3);
  }

  show(t) {
    this.frame = t;
    this.scrub.value = t;
    this.label.textContent = `${this.times[t].toFixed(2)} s · frame ${t + 1}/${this.T}`;
    this.onFrame(this.row(t), t);
    this.draw();
  }

  start() {
    if (this.frame >= this.T - 1) this.frame = 0;
    this.playing = true;
    this.play.textContent = "❚❚";
    this.clock = this.times[this.frame];
    let last = performance.now();
    const step = (now) => {
      if (!this.playing) return;
      this.clock += ((now - last) / 1000) * +this.speed.value;
      last = now;
      let t = this.frame;
      while (t + 1 < this.T && this.times[t + 1] <= this.clock) t++;
      if (t >= this.T - 1 && this.clock > this.times[this.T - 1]) {
        if (this.loop.checked) { this.clock = this.times[0]; t = 0; } else { this.show(this.T - 1); this.pause(); return; }
      }
      if (t !== this.frame) this.show(t);
      requestAnimationFrame(step);
    };
    requestAnimationFrame(step);
  }

  pause() {
    this.playing = false;
    this.play.textContent = "▶";
  }

  draw() {
    const c = this.canvas, g = c.getContext("2d");
    const w = (c.width = c.clientWidth || 600), h = (c.height = c.clientHeight || 80);
    g.clearRect(0, 0, w, h);
    const colors = ["#ffb347", "#6fc3ff", "#9be37b", "#ff7b9c", "#d6a2ff", "#ffe66d"];
    let i = 0;
    for (const k of this.W ? this.selected : []) {
      g.strokeStyle = colors[i % colors.length];
      g.beginPath();
      for (let t = 0; t < this.T; t++) {
        const x = (t / Math.max(this.T - 1, 1)) * w, y = h - 4 - this.W[t * this.K + k] * (h - 8);
        if (t === 0) g.moveTo(x, y); else g.lineTo(x, y);
      }
      g.stroke();
      g.fillStyle = g.strokeStyle;
      g.fillText(this.names[k], 6, 12 + 12 * i);
      i++;
    }
    const x = (this.frame / Math.max(this.T - 1, 1)) * w;
    g.strokeStyle = "#fff";
    g.beginPath(); g.moveTo(x, 0); g.lineTo(x, h); g.stroke();
  }
}
