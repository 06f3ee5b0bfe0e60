// Builds the viewer's copy of three.js from node_modules into src/blendrig/viewer/static/vendor/,
// so the page loads it from the blendrig server (nothing from a CDN): ONE minified module,
// three.bundle.js, that exports exactly what the page's own modules use (every `THREE.Name` in
// static/*.js, and OrbitControls), made by esbuild (pinned in package.json). The whole library
// is 2.1 MB of source in three files; the page parsed and ran all of it before its first line
// (~140 ms of a 1 s page load on a 2-core machine, measured); the bundle is ~0.6 MB.
// `make viewer` runs this again when a static/*.js file changes (a new THREE.Name needs a
// rebuild; tests/viewer/test_vendor.py says so when the bundle lacks a name).
import { build } from "esbuild";
import { copyFileSync, mkdirSync, readFileSync, readdirSync, writeFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const three = join(here, "node_modules", "three");
const staticDir = join(here, "..", "..", "src", "blendrig", "viewer", "static");
const out = join(staticDir, "vendor");
mkdirSync(out, { recursive: true });

const names = new Set();
for (const f of readdirSync(staticDir).filter((f) => f.endsWith(".js"))) {
  for (const m of readFileSync(join(staticDir, f), "utf8").matchAll(/\bTHREE\.([A-Za-z_$][\w$]*)/g)) names.add(m[1]);
}
if (names.size === 0) throw new Error(`no THREE.Name in ${staticDir}/*.js: check the build step`);
const entry = [
  `export { ${[...names].sort().join(", ")} } from "three";`,
  `export { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";`,
].join("\n");

await build({
  stdin: { contents: entry, resolveDir: here, sourcefile: "three-entry.js" },
  bundle: true, minify: true, format: "esm", target: "es2022", legalComments: "eof",
  outfile: join(out, "three.bundle.js"), logLevel: "warning",
});
copyFileSync(join(three, "LICENSE"), join(out, "LICENSE-three.txt"));
const version = JSON.parse(readFileSync(join(three, "package.json"), "utf8")).version;
writeFileSync(join(out, "VERSION.txt"), `three ${version}\n`);
console.log(`three ${version} (${names.size} names and OrbitControls) -> ${join(out, "three.bundle.js")}`);
