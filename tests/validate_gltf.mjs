// Validate glTF files with the Khronos glTF-Validator (npm gltf-validator, pinned in package.json).
// Usage: node tests/validate_gltf.mjs FILE [FILE...]
// Prints one JSON array: [{file, errors, warnings, messages: [{code, severity, message, pointer}]}].
// Exit code 0 when every file was validated (whatever it found), 2 on a usage/runtime failure.
import fs from 'node:fs';
import path from 'node:path';
import { createRequire } from 'node:module';

const require = createRequire(import.meta.url);
const validator = require('gltf-validator');

async function validate(file) {
  const full = path.resolve(file);
  const bytes = new Uint8Array(fs.readFileSync(full));
  const report = await validator.validateBytes(bytes, {
    uri: path.basename(full),
    maxIssues: 200,
    externalResourceFunction: (uri) => new Promise((resolve, reject) => {
      const p = path.resolve(path.dirname(full), decodeURIComponent(uri));
      fs.readFile(p, (err, data) => (err ? reject(err.toString()) : resolve(new Uint8Array(data))));
    }),
  });
  const issues = report.issues;
  return {
    file,
    errors: issues.numErrors,
    warnings: issues.numWarnings,
    messages: issues.messages.map((m) => ({
      code: m.code, severity: m.severity, message: m.message, pointer: m.pointer,
    })),
  };
}

const files = process.argv.slice(2);
if (files.length === 0) {
  console.error('usage: node validate_gltf.mjs FILE [FILE...]');
  process.exit(2);
}
try {
  const out = [];
  for (const f of files) out.push(await validate(f));
  process.stdout.write(JSON.stringify(out));
} catch (e) {
  console.error(`validate_gltf: ${e}`);
  process.exit(2);
}
