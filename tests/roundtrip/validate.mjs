// Runs the Khronos glTF validator on every .glb/.gltf given; exit 1 on any error or warning.
// Usage: node validate.mjs [--json REPORTS.json] FILE...
// Infos and hints are printed but allowed.
import fs from 'node:fs';
import path from 'node:path';
import { requirePackage } from './node_modules.mjs';

const validator = requirePackage('gltf-validator');

const args = process.argv.slice(2);
let jsonOut = null;
const files = [];
for (let i = 0; i < args.length; i++) {
  if (args[i] === '--json') jsonOut = args[++i];
  else files.push(args[i]);
}
if (files.length === 0) {
  console.error('usage: node validate.mjs [--json REPORTS.json] FILE.glb|FILE.gltf...');
  process.exit(2);
}

const SEVERITY = ['error', 'warning', 'info', 'hint'];
let failed = 0;
const reports = {};
for (const file of files) {
  const dir = path.dirname(path.resolve(file));
  let report;
  try {
    report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
      uri: path.basename(file),
      maxIssues: 0, // report everything
      // side files of a .gltf come from its folder
      externalResourceFunction: (uri) =>
        new Promise((ok, err) => {
          try {
            ok(new Uint8Array(fs.readFileSync(path.join(dir, decodeURIComponent(uri)))));
          } catch (e) {
            err(e.toString());
          }
        }),
    });
  } catch (e) {
    console.log(`${file}: validator failed: ${e}`);
    failed++;
    continue;
  }
  reports[file] = report;
  const is = report.issues;
  const info = report.info || {};
  console.log(
    `${file}: ${is.numErrors} errors, ${is.numWarnings} warnings, ${is.numInfos} infos, ${is.numHints} hints; ` +
      `maxInfluences ${info.maxInfluences}, morphs ${info.hasMorphTargets}, skins ${info.hasSkins}, ` +
      `animations ${info.animationCount}, vertices ${info.totalVertexCount}`,
  );
  for (const m of is.messages) {
    console.log(`  ${SEVERITY[m.severity] || m.severity} ${m.code} at ${m.pointer || m.offset || '-'}: ${m.message}`);
  }
  if (is.numErrors > 0 || is.numWarnings > 0) failed++;
}
if (jsonOut) fs.writeFileSync(jsonOut, JSON.stringify(reports, null, 1));
console.log(`validated ${files.length} files: ${failed} with errors or warnings`);
process.exit(failed ? 1 : 0);
