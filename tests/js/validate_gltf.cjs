// Validate glTF files with the Khronos glTF validator and print one JSON report per file, one per line.
// Usage: node validate_gltf.cjs VALIDATOR_MODULE_DIR FILE...
// (The module directory is passed in because the validator lives in a cache, not next to this script.)
"use strict";
const fs = require("fs");
const path = require("path");

const validator = require(process.argv[2]);

async function main() {
  for (const file of process.argv.slice(3)) {
    const dir = path.dirname(file);
    const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
      uri: path.basename(file),
      maxIssues: 100,
      externalResourceFunction: (uri) =>
        new Promise((resolve, reject) =>
          fs.readFile(path.resolve(dir, decodeURIComponent(uri)), (err, data) =>
            err ? reject(err) : resolve(new Uint8Array(data)))),
    });
    process.stdout.write(JSON.stringify(report) + "\n");
  }
}

main().catch((err) => {
  process.stderr.write(String(err && err.stack ? err.stack : err) + "\n");
  process.exit(1);
});
