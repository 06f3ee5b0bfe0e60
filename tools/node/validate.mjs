#!/usr/bin/env node
// Run the Khronos glTF validator (npm package gltf-validator) on one .glb/.gltf file and print
// its JSON report on stdout. Exit code: 0 when the report has no errors, 1 when it has errors,
// 2 when the file cannot be read or the validator cannot run.
//
//   node tools/node/validate.mjs FILE [--max-issues N]
import { readFile } from "node:fs/promises";
import { createRequire } from "node:module";
import path from "node:path";

const require = createRequire(import.meta.url);

const args = process.argv.slice(2);
if (args.length < 1 || args[0] === "-h" || args[0] === "--help") {
  console.error("usage: node validate.mjs FILE [--max-issues N]");
  process.exit(2);
}
const file = path.resolve(args[0]);
let maxIssues = 0; // 0 = unlimited
const mi = args.indexOf("--max-issues");
if (mi >= 0) maxIssues = Number(args[mi + 1]);

let validator;
try {
  validator = require("gltf-validator");
} catch (err) {
  console.error(`gltf-validator is not installed (cd tools/node && npm install): ${err.message}`);
  process.exit(2);
}

let data;
try {
  data = await readFile(file);
} catch (err) {
  console.error(`cannot read ${file}: ${err.message}`);
  process.exit(2);
}

// External buffers and images are resolved next to the file, so .gltf files with uris validate.
const externalResourceFunction = async (uri) =>
  new Uint8Array(await readFile(path.resolve(path.dirname(file), decodeURIComponent(uri))));

try {
  const report = await validator.validateBytes(new Uint8Array(data), {
    uri: path.basename(file),
    maxIssues,
    writeTimestamp: false,
    externalResourceFunction,
  });
  console.log(JSON.stringify(report, null, 1));
  process.exit(report.issues && report.issues.numErrors > 0 ? 1 : 0);
} catch (err) {
  console.error(`validator failed on ${file}: ${err}`);
  process.exit(2);
}
