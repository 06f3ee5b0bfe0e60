// The page's downloads from its server: JSON, bytes, and the main rig's bytes as they stream in.
export async function getJSON(url, early) {
  const r = await (early || fetch(url, { cache: "no-store" }));
  const body = await r.json().catch(() => ({ error: `${url}: HTTP ${r.status}` }));
  if (!r.ok) throw new Error(body.error || `${url}: HTTP ${r.status}`);
  return body;
}

// The bytes of `url` (ArrayBuffer) as they stream in: { buf, head, done }, head resolving once
// the first `headBytes` arrived (the views made on buf see the rest when it comes), done once
// all did. The main rig's neutral and faces come first: the page draws them before the deltas.
export async function streamBytes(url, early, headBytes) {
  const r = await (early || fetch(url, { cache: "no-store" }));
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status} ${await r.text()}`);
  const total = +r.headers.get("Content-Length");
  if (!total || !r.body) { const buf = await r.arrayBuffer(); return { buf, head: Promise.resolve(), done: Promise.resolve() }; }
  const buf = new ArrayBuffer(total), bytes = new Uint8Array(buf), reader = r.body.getReader();
  let got = 0, headIn;
  const head = new Promise((resolve) => { headIn = resolve; });
  const done = (async () => {
    for (;;) {
      const { value, done: end } = await reader.read();
      if (end) break;
      if (got + value.length > total) throw new Error(`${url}: more bytes than announced`);
      bytes.set(value, got);
      got += value.length;
      if (got >= headBytes) headIn();
    }
    if (got !== total) throw new Error(`${url}: the download stopped at ${got} of ${total} bytes`);
    headIn();
  })();
  done.catch(() => headIn());  // head waits no longer; done's error is reported where awaited
  return { buf, head, done };
}

export async function getBytes(url, early) {
  const r = await (early || fetch(url, { cache: "no-store" }));
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status} ${await r.text()}`);
  return r.arrayBuffer();
}

// The first load's requests, sent before the page builds its renderer (the main rig is always
// rig 0); a reload (a new target) asks again. A failure is reported where load() awaits them.
export function ask(url) {
  const r = fetch(url);  // as index.html's preload asked (no-store would not reuse it)
  r.catch(() => {});  // not an unhandled rejection before load() gets there
  return r;
}
