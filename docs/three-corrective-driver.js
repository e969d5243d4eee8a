// Reference three.js driver for bodyport's pose-corrective morph targets.
//
// A bodyport glTF stores each corrective as a morph target whose weight is one entry of
// (R - I), R the 3x3 rotation matrix of a joint node's *local* quaternion (rest rotations are
// identity). The file's default weights match its own pose only; when an application poses
// the bones itself, call updateCorrectives() after changing bone quaternions and before
// rendering, and the body deforms as `bodyport pose` computes it.
//
//   import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
//   import { correctiveDriver } from './three-corrective-driver.js';
//   const gltf = await new GLTFLoader().loadAsync('avatar.glb');
//   const drive = correctiveDriver(gltf);        // finds the mesh, its bones and the targets
//   bone.quaternion.setFromAxisAngle(axis, angle);
//   drive();                                     // morphTargetInfluences follow the bones
//
// Only the corrective targets are written; shape, expression and DMPL weights stay as set.
//
// Two map forms (docs/GUIDE.md, map version 3): `correctives.form` "joints" lists one target per
// entry of each joint's R - I; "basis" carries an eigen-corrective basis, N targets whose
// weights are w = A f, A the N x F matrix `correctives.basis.matrix` (row-major) and f the pose
// features: R - I of every joint in `featureJoints`, each row-major. Both are linear in R - I,
// so the same bones drive either.
// `bodyport view` embeds this file unchanged and its page calls updateCorrectives() every frame
// (one driver for the viewer and for applications).

/**
 * Corrective weight of entry (row, col) of R - I for a unit quaternion q = {x, y, z, w}.
 * @returns {number}
 */
export function correctiveWeight(q, row, col) {
  const { x, y, z, w } = q;
  // rotation matrix of q, row-major: R[row][col]
  const R = [
    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
  ];
  return R[row][col] - (row === col ? 1 : 0);
}

/**
 * Sets mesh.morphTargetInfluences of every corrective target from the joints' local quaternions.
 * @param {import('three').Mesh} mesh the skinned mesh (one primitive)
 * @param {{targets: {target: number, joint: number, row: number, col: number}[]}} correctives
 *        mesh.extras.bodyport.correctives (GLTFLoader puts it in mesh.userData.bodyport)
 * @param {import('three').Object3D[]} joints the node object of each model joint, index = joint
 */
export function updateCorrectives(mesh, correctives, joints) {
  const influences = mesh.morphTargetInfluences;
  if (correctives.form === 'basis') {
    const w = basisWeights(correctives.basis, joints.map((o) => o.quaternion));
    correctives.basis.targets.forEach((t, i) => {
      influences[t] = w[i];
    });
    return;
  }
  if (!correctives.targets.length) return; // a model without correctives (e.g. MakeHuman)
  for (const { target, joint, row, col } of correctives.targets) {
    influences[target] = correctiveWeight(joints[joint].quaternion, row, col);
  }
}

/**
 * The pose features f of the basis form: for each joint of basis.featureJoints, the 9 entries of
 * its R - I, row-major.
 * @param {{featureJoints: number[]}} basis correctives.basis of the map
 * @param {{x: number, y: number, z: number, w: number}[]} quats local quaternion of each joint
 * @returns {Float64Array}
 */
export function poseFeatures(basis, quats) {
  const f = new Float64Array(9 * basis.featureJoints.length);
  basis.featureJoints.forEach((j, b) => {
    for (let row = 0; row < 3; row++) {
      for (let col = 0; col < 3; col++) f[9 * b + 3 * row + col] = correctiveWeight(quats[j], row, col);
    }
  });
  return f;
}

/**
 * The basis weights w = A f (one per row of basis.matrix, in basis.targets order).
 * @param {{featureJoints: number[], matrix: number[], cols: number, targets: number[]}} basis
 * @param {{x: number, y: number, z: number, w: number}[]} quats local quaternion of each joint
 * @returns {Float64Array}
 */
export function basisWeights(basis, quats) {
  const f = poseFeatures(basis, quats);
  const { matrix, cols } = basis;
  const w = new Float64Array(basis.targets.length);
  for (let i = 0; i < w.length; i++) {
    let s = 0;
    const o = i * cols;
    for (let c = 0; c < cols; c++) s += matrix[o + c] * f[c];
    w[i] = s;
  }
  return w;
}

/**
 * The target indices the correctives of a map drive, in either form.
 * @returns {number[]}
 */
export function correctiveTargets(correctives) {
  if (!correctives) return [];
  if (correctives.form === 'basis') return correctives.basis.targets.slice();
  return correctives.targets.map((t) => t.target);
}

/**
 * The joint node objects of a loaded glTF, in model joint order (extras.bodyport.jointNodes).
 * @param {object} gltf the result of GLTFLoader
 * @param {number[]} jointNodes glTF node index of each joint
 * @returns {import('three').Object3D[]}
 */
export function jointObjects(gltf, jointNodes) {
  const byNode = new Map();
  gltf.scene.traverse((obj) => {
    const assoc = gltf.parser.associations.get(obj);
    // bones are registered under their node index; meshes too (skip those, keep the first)
    if (assoc && assoc.nodes !== undefined && !byNode.has(assoc.nodes)) byNode.set(assoc.nodes, obj);
  });
  return jointNodes.map((n) => {
    const obj = byNode.get(n);
    if (!obj) throw new Error(`bodyport: no object for joint node ${n}`);
    return obj;
  });
}

/**
 * Finds the bodyport mesh in a loaded glTF and returns a function that updates its correctives.
 * @param {object} gltf the result of GLTFLoader
 * @returns {() => void}
 */
export function correctiveDriver(gltf) {
  let mesh = null;
  gltf.scene.traverse((obj) => {
    if (obj.isSkinnedMesh && obj.userData && obj.userData.bodyport) mesh = obj;
  });
  if (!mesh) throw new Error('bodyport: no skinned mesh with userData.bodyport');
  const meta = mesh.userData.bodyport;
  const joints = jointObjects(gltf, meta.jointNodes);
  return () => updateCorrectives(mesh, meta.correctives, joints);
}
