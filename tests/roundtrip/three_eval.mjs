// Skinned vertex positions of glTF files as three.js computes them on the CPU (GLTFLoader in Node).
//
// Usage: node three_eval.mjs CASES.json [REPORT.json]
// CASES.json: [{"glb": path, "out_npy": path, "out_driven_npy": optional path,
//               "times": optional list of seconds in an animation,
//               "animation": optional index of that animation (default 0)}, ...]
//   out_npy         morph weights as in the file (node.weights, else mesh.weights)
//   out_driven_npy  corrective weights recomputed from the joint quaternions by
//                   docs/three-corrective-driver.js (other weights as in the file); the file's
//                   corrective weights are zeroed first, so none of them can survive
// Points are (N, 3) float64 in glTF scene axes, one row per glTF vertex in glTF order, root
// conversion left in (the comparer undoes bodyport_root). With "times" the arrays are (T, N, 3),
// the animation played once and clamped (LoopOnce), so t = duration does not wrap to 0. REPORT.json records each case or its
// error; a failed case does not stop the others, and any failure exits 1.
import fs from 'node:fs';
import path from 'node:path';
import { importFile } from './node_modules.mjs';

// the same file GLTFLoader's `import 'three'` resolves to, so there is one copy of THREE
const THREE = await importFile('three', 'build/three.module.js');
const { GLTFLoader } = await importFile('three', 'examples/jsm/loaders/GLTFLoader.js');
const { MeshoptDecoder } = await importFile('three', 'examples/jsm/libs/meshopt_decoder.module.js'); // compress: EXT_meshopt_compression
const driver = await import(new URL('../../docs/three-corrective-driver.js', import.meta.url).href);

// GLTFLoader's FileLoader references ProgressEvent, which Node lacks
if (typeof globalThis.ProgressEvent === 'undefined') {
  globalThis.ProgressEvent = class ProgressEvent extends Event {
    constructor(type, init = {}) {
      super(type);
      Object.assign(this, { lengthComputable: false, loaded: 0, total: 0 }, init);
    }
  };
}

/** Bytes GLTFLoader can parse without touching the file system: .gltf side files become data URIs. */
function readForParse(file) {
  const bytes = fs.readFileSync(file);
  if (bytes.subarray(0, 4).toString('latin1') === 'glTF') {
    return bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength);
  }
  const doc = JSON.parse(bytes.toString('utf8'));
  for (const list of [doc.buffers || [], doc.images || []]) {
    for (const item of list) {
      if (item.uri && !item.uri.startsWith('data:')) {
        const side = fs.readFileSync(path.join(path.dirname(file), decodeURIComponent(item.uri)));
        item.uri = `data:application/octet-stream;base64,${side.toString('base64')}`;
      }
    }
  }
  return JSON.stringify(doc);
}

function parse(file) {
  return new Promise((ok, err) => new GLTFLoader().setMeshoptDecoder(MeshoptDecoder).parse(readForParse(file), '', ok, (e) => err(new Error(`${file}: ${e}`))));
}

/** Writes a float64 array of `shape` as .npy. */
function saveNpy(file, data, shape) {
  let header = `{'descr': '<f8', 'fortran_order': False, 'shape': (${shape.join(', ')},), }`;
  const pad = 64 - ((10 + header.length + 1) % 64);
  header += ' '.repeat(pad % 64) + '\n';
  const head = Buffer.alloc(10);
  head.write('\x93NUMPY', 0, 'latin1');
  head[6] = 1;
  head[7] = 0;
  head.writeUInt16LE(header.length, 8);
  fs.writeFileSync(file, Buffer.concat([head, Buffer.from(header, 'latin1'), Buffer.from(data.buffer, data.byteOffset, data.byteLength)]));
}

function skinnedPoints(mesh) {
  const n = mesh.geometry.attributes.position.count;
  const out = new Float64Array(n * 3);
  const v = new THREE.Vector3();
  for (let i = 0; i < n; i++) {
    mesh.getVertexPosition(i, v);
    v.applyMatrix4(mesh.matrixWorld);
    out[3 * i] = v.x;
    out[3 * i + 1] = v.y;
    out[3 * i + 2] = v.z;
  }
  return out;
}

async function evalCase(c) {
  const gltf = await parse(c.glb);
  const meshes = [];
  gltf.scene.traverse((o) => {
    if (o.isSkinnedMesh) meshes.push(o);
  });
  if (meshes.length !== 1) throw new Error(`${c.glb}: expected one SkinnedMesh, found ${meshes.length}`);
  const mesh = meshes[0];
  const meta = mesh.userData.bodyport;
  if (!meta) throw new Error(`${c.glb}: the SkinnedMesh has no userData.bodyport (mesh.extras.bodyport)`);
  const n = mesh.geometry.attributes.position.count;
  const info = { glb: c.glb, vertices: n, targets: (mesh.morphTargetInfluences || []).length };
  let mixer = null;
  if (c.times) {
    const index = c.animation || 0;
    if (!(index < gltf.animations.length)) {
      throw new Error(`${c.glb}: times of animation ${index} given, but the file has ${gltf.animations.length}`);
    }
    mixer = new THREE.AnimationMixer(gltf.scene);
    const action = mixer.clipAction(gltf.animations[index]);
    info.animation = index;
    info.clip = gltf.animations[index].name;
    info.duration = gltf.animations[index].duration;
    action.setLoop(THREE.LoopOnce, 1);
    action.clampWhenFinished = true;
    action.play();
  }
  const drive = c.out_driven_npy ? driver.correctiveDriver(gltf) : null;
  const times = c.times || [null];
  const plain = [];
  const driven = [];
  let maxDiff = 0;
  for (const t of times) {
    if (mixer) mixer.setTime(t);
    gltf.scene.updateMatrixWorld(true);
    const fileWeights = Array.from(mesh.morphTargetInfluences || []);
    plain.push(skinnedPoints(mesh));
    if (drive) {
      const w0 = mesh.morphTargetInfluences || [];
      for (const { target } of meta.correctives.targets) w0[target] = 0;
      drive();
      const w = mesh.morphTargetInfluences || [];
      for (let i = 0; i < w.length; i++) maxDiff = Math.max(maxDiff, Math.abs(w[i] - fileWeights[i]));
      driven.push(skinnedPoints(mesh));
      fileWeights.forEach((x, i) => (w[i] = x)); // the next time starts from the file again
    }
  }
  const shape = c.times ? [times.length, n, 3] : [n, 3];
  const join = (parts) => {
    const all = new Float64Array(parts.length * n * 3);
    parts.forEach((p, i) => all.set(p, i * n * 3));
    return all;
  };
  saveNpy(c.out_npy, join(plain), shape);
  if (drive) {
    info.driven_targets = meta.correctives.targets.length;
    info.max_driven_minus_file_weight = maxDiff;
    saveNpy(c.out_driven_npy, join(driven), shape);
  }
  return info;
}

async function main() {
  const [casesFile, reportFile] = process.argv.slice(2);
  if (!casesFile) {
    console.error('usage: node three_eval.mjs CASES.json [REPORT.json]');
    process.exit(2);
  }
  const cases = JSON.parse(fs.readFileSync(casesFile, 'utf8'));
  const report = [];
  let failed = 0;
  for (const c of cases) {
    // one bad case must not hide the others: record it, go on, exit 1 at the end
    try {
      report.push(await evalCase(c));
      console.log(`three_eval: ${c.glb} -> ${c.out_npy}`);
    } catch (e) {
      failed++;
      report.push({ glb: c.glb, error: String(e && e.stack ? e.stack : e) });
      console.error(`three_eval: ${c.glb} FAILED: ${e && e.stack ? e.stack : e}`);
    }
  }
  if (reportFile) fs.writeFileSync(reportFile, JSON.stringify(report, null, 1) + '\n');
  if (failed) process.exit(1);
}

main().catch((e) => {
  console.error(e && e.stack ? e.stack : e);
  process.exit(1);
});
