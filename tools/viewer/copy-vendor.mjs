// Copies three.js's module build and its OrbitControls addon from node_modules into the
// viewer's static/vendor/ folder, so the page loads them from the blendrig server (nothing
// from a CDN). OrbitControls imports the bare name 'three', which a browser resolves only
// through an import map (an inline script the page's CSP forbids): it is rewritten to the
// relative file here.
import { copyFileSync, mkdirSync, readFileSync, writeFileSync } from "node:fs";
import { dirname, join } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const three = join(here, "node_modules", "three");
const out = join(here, "..", "..", "src", "blendrig", "viewer", "static", "vendor");
mkdirSync(out, { recursive: true });
for (const f of ["three.module.js", "three.core.js"]) copyFileSync(join(three, "build", f), join(out, f));
copyFileSync(join(three, "LICENSE"), join(out, "LICENSE-three.txt"));
const controls = readFileSync(join(three, "examples", "jsm", "controls", "OrbitControls.js"), "utf8");
const rewritten = controls.replace(/from\s+['"]three['"]/g, "from './three.module.js'");
if (rewritten === controls) throw new Error("OrbitControls.js no longer imports 'three': check the copy step");
writeFileSync(join(out, "OrbitControls.js"), rewritten);
const version = JSON.parse(readFileSync(join(three, "package.json"), "utf8")).version;
writeFileSync(join(out, "VERSION.txt"), `three ${version}\n`);
console.log(`three ${version} -> ${out}`);
