// Validate glTF 2.0 files (.glb / .gltf) with the Khronos glTF-Validator.
//
// Usage: node validate.mjs FILE...
// Prints one line per file with the error / warning / info / hint counts, and every error and warning message.
// Exit status: 0 when every file has 0 errors and 0 warnings, 1 when any file has an error or a warning
// (or cannot be read), 3 when the `gltf-validator` package is not installed (run `npm install` here first).
import { readFile } from 'node:fs/promises';
import path from 'node:path';

let validator;
try {
  validator = await import('gltf-validator');
} catch (e) {
  console.error(`gltf-validator package not installed (run "npm install" in ${path.dirname(new URL(import.meta.url).pathname)}): ${e.message}`);
  process.exit(3);
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error('usage: node validate.mjs FILE...');
  process.exit(2);
}

let failed = false;
for (const file of files) {
  let bytes;
  try {
    bytes = new Uint8Array(await readFile(file));
  } catch (e) {
    console.log(`${file}: cannot read: ${e.message}`);
    failed = true;
    continue;
  }
  const dir = path.dirname(file);
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(file),
    maxIssues: 0,
    externalResourceFunction: (uri) =>
      readFile(path.join(dir, decodeURIComponent(uri))).then((b) => new Uint8Array(b)),
  });
  const n = report.issues;
  console.log(`${file}: errors=${n.numErrors} warnings=${n.numWarnings} infos=${n.numInfos} hints=${n.numHints}`);
  const infos = new Map();
  for (const m of n.messages) {
    if (m.severity <= 1) {
      console.log(`  ${m.severity === 0 ? 'ERROR' : 'WARNING'} ${m.code} at ${m.pointer ?? ''}: ${m.message}`);
    } else {
      infos.set(m.code, (infos.get(m.code) ?? 0) + 1);
    }
  }
  if (infos.size > 0) {
    console.log(`  infos/hints: ${[...infos].map(([c, k]) => `${c} x${k}`).join(', ')}`);
  }
  if (n.numErrors > 0 || n.numWarnings > 0) failed = true;
}
process.exit(failed ? 1 : 0);
