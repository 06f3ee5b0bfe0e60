#!/usr/bin/env node
// Bundle three.js, its GLTFLoader and @pixiv/three-vrm (pinned in package.json) into ONE ES
// module for the browser test of the VRM files blendrig writes (tests/viewer/test_vrm_browser.py):
//
//   node tools/node/vrm-bundle.mjs OUT.js
//
// The module exports THREE, GLTFLoader, VRMLoaderPlugin and VRMUtils. Nothing is fetched: esbuild
// and the packages come from node_modules (`make test` runs `npm install` here).
import { build } from "esbuild";
import { dirname } from "node:path";
import { fileURLToPath } from "node:url";

const here = dirname(fileURLToPath(import.meta.url));
const out = process.argv[2];
if (!out) {
  console.error("usage: node vrm-bundle.mjs OUT.js");
  process.exit(2);
}
const entry = [
  `export * as THREE from "three";`,
  `export { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";`,
  `export { VRMLoaderPlugin, VRMUtils } from "@pixiv/three-vrm";`,
].join("\n");
await build({
  stdin: { contents: entry, resolveDir: here, sourcefile: "vrm-entry.js" },
  bundle: true, format: "esm", target: "es2022", outfile: out, logLevel: "warning",
});
