// docs/three-corrective-driver.js computes the same eigen-corrective basis weights as bodyport's
// Rust rig: an animated basis export of the bundled MakeHuman sample (162 learned correctives)
// is read here without three.js (a small GLB reader), and at several keys the driver's
// w = A f from the key's joint quaternions is compared with the file's weight track, which
// the Rust side wrote. Plain node (no browser): `node --test tests/browser/basis-driver.test.mjs`
// with BODYPORT_BIN set (default target/release/bodyport); run.sh runs it too.
import assert from 'node:assert/strict';
import { spawnSync } from 'node:child_process';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { test } from 'node:test';

import { basisWeights, correctiveTargets } from '../../docs/three-corrective-driver.js';

const REPO = path.resolve(path.dirname(new URL(import.meta.url).pathname), '../..');
const BIN = process.env.BODYPORT_BIN || path.join(REPO, 'target/release/bodyport');
const TOL = JSON.parse(fs.readFileSync(path.join(REPO, 'tests/tolerances.json'), 'utf8'));

/** JSON and binary chunks of a .glb. */
function readGlb(bytes) {
  const dv = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  assert.equal(dv.getUint32(0, true), 0x46546c67, 'glTF magic');
  let at = 12;
  let json = null;
  let bin = null;
  while (at < bytes.length) {
    const len = dv.getUint32(at, true);
    const type = dv.getUint32(at + 4, true);
    const body = bytes.subarray(at + 8, at + 8 + len);
    if (type === 0x4e4f534a) json = JSON.parse(new TextDecoder().decode(body));
    if (type === 0x004e4942) bin = body;
    at += 8 + len;
  }
  return { json, bin };
}

/** A dense FLOAT accessor as a Float32Array (animation inputs and outputs are). */
function floats(glb, index) {
  const acc = glb.json.accessors[index];
  assert.equal(acc.componentType, 5126, 'float accessor');
  assert.equal(acc.sparse, undefined, 'dense accessor');
  const view = glb.json.bufferViews[acc.bufferView];
  const per = { SCALAR: 1, VEC3: 3, VEC4: 4 }[acc.type];
  const start = glb.bin.byteOffset + (view.byteOffset || 0) + (acc.byteOffset || 0);
  const copy = glb.bin.buffer.slice(start, start + 4 * per * acc.count);
  return new Float32Array(copy);
}

test('basis weights from the JS driver match the Rust rig\'s weight track', () => {
  const dir = fs.mkdtempSync(path.join(os.tmpdir(), 'bodyport-basis-'));
  const out = path.join(dir, 'walk.glb');
  const clip = path.join(REPO, 'samples/makehuman_walk.npz');
  const r = spawnSync(BIN, ['export', '--motion', clip, '--frames', '0:40', '--corrective-basis', '24', '-o', out], { encoding: 'utf8' });
  assert.equal(r.status, 0, r.stderr);
  assert.match(r.stderr, /corrective basis: 24 targets/);
  const glb = readGlb(fs.readFileSync(out));
  const map = glb.json.meshes[0].extras.bodyport;
  assert.equal(map.version, 3);
  assert.equal(map.correctives.form, 'basis');
  const basis = map.correctives.basis;
  assert.deepEqual(correctiveTargets(map.correctives), basis.targets);

  const anim = glb.json.animations[0];
  const meshNode = glb.json.nodes.findIndex((n) => n.mesh === 0);
  const rotation = new Map(); // node -> Float32Array of keys x 4
  let weights = null;
  for (const ch of anim.channels) {
    const out = floats(glb, anim.samplers[ch.sampler].output);
    if (ch.target.path === 'rotation') rotation.set(ch.target.node, out);
    if (ch.target.path === 'weights' && ch.target.node === meshNode) weights = out;
  }
  assert.ok(weights, 'a morph weight track');
  const nTargets = glb.json.meshes[0].primitives[0].targets.length;
  const keys = weights.length / nTargets;
  let largest = 0;
  for (const key of [0, 9, Math.floor(keys / 2), keys - 1]) {
    const quats = map.jointNodes.map((n) => {
      const q = rotation.get(n);
      return { x: q[4 * key], y: q[4 * key + 1], z: q[4 * key + 2], w: q[4 * key + 3] };
    });
    const w = basisWeights(basis, quats);
    basis.targets.forEach((t, i) => {
      const tracked = weights[key * nTargets + t];
      largest = Math.max(largest, Math.abs(tracked));
      assert.ok(Math.abs(w[i] - tracked) <= TOL.morph_weight, `key ${key} row ${i}: driver ${w[i]}, track ${tracked}`);
    });
  }
  // the comparison can fail: the walk bends the joints, so the weights are far from zero
  assert.ok(largest > TOL.significant_m, `largest basis weight ${largest}`);
  fs.rmSync(dir, { recursive: true, force: true });
});
