// The slider panel: one slider and one number box per target, grouped by region, searchable;
// the app is told of every change through the callbacks given to buildSliders.
const REGIONS = ["eyes", "brows", "jaw", "mouth", "cheeks", "nose", "tongue", "other"];

// on: { start() before a change, input(k, v) while a slider moves, entry(k, v) a typed value,
//       pick(k, checked) a target ticked for the curves }
export function buildSliders(desc, on) {
  const box = document.getElementById("sliders");
  box.textContent = "";
  const groups = new Map();
  desc.names.forEach((name, k) => {
    const region = desc.regions[k];
    if (!groups.has(region)) {
      const det = document.createElement("details");
      det.open = true;
      det.append(document.createElement("summary"));
      det.firstChild.textContent = region;
      groups.set(region, det);
    }
    const [lo, hi] = desc.limits[k];
    const row = document.createElement("div");
    const driven = (desc.drivers || []).some((d) => d.target === k);
    row.className = "slider" + (desc.muted[k] ? " muted" : "") + (driven ? " driven" : "");
    row.dataset.name = name.toLowerCase();
    row.innerHTML = `<label><input type="checkbox" class="pick"> <span></span></label>` +
      `<input type="range" min="${+lo}" max="${+hi}" step="0.001" data-k="${k}">` +
      `<input type="number" min="${+lo}" max="${+hi}" step="0.01" data-k="${k}">`;
    row.querySelector("span").textContent = name;  // names come from a file: never as HTML
    row.querySelector("label").title = driven ? `${name} (driven: follows the targets its driver reads)` : name;
    if (driven) row.querySelectorAll("input[data-k]").forEach((el) => { el.disabled = true; });
    groups.get(region).append(row);
  });
  for (const region of REGIONS) if (groups.has(region)) box.append(groups.get(region));
  box.querySelectorAll("input[type=range]").forEach((el) => {
    el.addEventListener("pointerdown", () => on.start());
    el.addEventListener("keydown", () => on.start());
    el.addEventListener("input", () => {
      on.input(+el.dataset.k, +el.value);
      el.nextElementSibling.value = (+el.value).toFixed(3);
    });
  });
  box.querySelectorAll("input[type=number]").forEach((el) => {
    el.addEventListener("change", () => {
      const v = parseFloat(el.value);
      if (Number.isFinite(v)) on.entry(+el.dataset.k, v);  // may go past the slider's range on purpose
    });
  });
  box.querySelectorAll("input.pick").forEach((el, k) => el.addEventListener("change", () => on.pick(k, el.checked)));
}

// The sliders show weights w (only targets `only`, when given).
export function syncSliders(w, only = null) {
  const els = only ? only.map((k) => document.querySelector(`#sliders input[type=range][data-k="${k}"]`))
    : document.querySelectorAll("#sliders input[type=range]");
  els.forEach((el) => {
    const v = w[+el.dataset.k];
    el.value = v;
    el.nextElementSibling.value = v.toFixed(3);
  });
}

export function filterSliders(text) {
  const q = text.trim().toLowerCase();
  document.querySelectorAll("#sliders .slider").forEach((row) => { row.hidden = !!q && !row.dataset.name.includes(q); });
  document.querySelectorAll("#sliders details").forEach((det) => { det.hidden = !det.querySelector(".slider:not([hidden])"); });
}
