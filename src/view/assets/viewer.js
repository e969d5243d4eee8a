// bodyport view: the page. Loads /avatar.glb, drives its pose correctives live through the one
// driver (docs/three-corrective-driver.js, served as /three-corrective-driver.js), plays its clips,
// poses joints by hand and shows the file's facts. window.__bodyport is a small hook for tests.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { correctiveTargets, jointObjects, updateCorrectives } from '/three-corrective-driver.js';

const $ = (id) => document.getElementById(id);
const BACKGROUND = 0x1d2127;

// ---- scene ---------------------------------------------------------------------------------
const host = $('view');
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
renderer.setClearColor(BACKGROUND);
host.appendChild(renderer.domElement);
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(35, 1, 0.01, 100);
const controls = new OrbitControls(camera, renderer.domElement);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8580, 2.4));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(2, 4, 3);
scene.add(sun);
const grid = new THREE.GridHelper(4, 40, 0x5a6474, 0x343b46);
scene.add(grid);

function resize() {
  const w = host.clientWidth || 1;
  const h = host.clientHeight || 1;
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener('resize', resize);
resize();

// ---- state ---------------------------------------------------------------------------------
const state = {
  gltf: null,
  mesh: null,
  meta: null,
  joints: [], // joint objects, model joint order
  correctiveTargets: [], // target indices driven by R - I
  mixer: null,
  action: null,
  clip: null,
  clipFps: 0,
  playing: false,
  speed: 1,
  live: true, // correctives driven from the bones
  heat: false,
  manual: new Map(), // joint index -> THREE.Quaternion set by the sliders
  morphOverride: new Map(), // target index -> weight set by the sliders
  driveMs: 0, // corrective update time summed over `drives` calls (shown once a second)
  drives: 0,
  heatMax: 0,
  baseColor: null,
  skinSets: [], // [skinIndex, skinWeight] attribute pairs, JOINTS_0 first
  influences: 0,
};

function setStatus(text, error = false) {
  $('status').textContent = text;
  $('status').classList.toggle('error', error);
}

// ---- one update: clip -> hand pose -> morph sliders -> correctives -> heat map ---------------
function applyState() {
  const { mesh, meta } = state;
  if (!mesh) return;
  for (const [j, q] of state.manual) state.joints[j].quaternion.copy(q);
  const w = mesh.morphTargetInfluences || [];
  for (const [t, v] of state.morphOverride) w[t] = v;
  if (meta && meta.correctives) {
    if (state.live) {
      const t0 = performance.now();
      updateCorrectives(mesh, meta.correctives, state.joints);
      state.driveMs += performance.now() - t0;
      state.drives++;
    } else {
      for (const t of state.correctiveTargets) w[t] = 0;
    }
  }
  if (state.heat) updateHeat();
  state.gltf.scene.updateMatrixWorld(true);
}

function step(dt) {
  if (state.mixer && state.playing) {
    state.mixer.update(dt * state.speed);
  }
  applyState();
  showTime();
  follow();
}

// the camera moves with the root joint's horizontal motion (scene Y is up)
const _root = new THREE.Vector3();
let _rootPrev = null;
function follow() {
  if (!state.joints.length) return;
  state.joints[0].getWorldPosition(_root);
  if (_rootPrev && $('follow').checked) {
    const dx = _root.x - _rootPrev.x;
    const dz = _root.z - _rootPrev.z;
    camera.position.x += dx;
    camera.position.z += dz;
    controls.target.x += dx;
    controls.target.z += dz;
  }
  _rootPrev = (_rootPrev || new THREE.Vector3()).copy(_root);
}

// ---- heat map: |sum of corrective weight x target offset| per vertex (rest space) ------------
function updateHeat() {
  const { mesh } = state;
  const geo = mesh.geometry;
  const n = geo.attributes.position.count;
  const d = new Float32Array(n * 3);
  const w = mesh.morphTargetInfluences;
  for (const t of state.correctiveTargets) {
    const wt = w[t];
    if (!wt) continue;
    const attr = geo.morphAttributes.position[t];
    if (attr.isInterleavedBufferAttribute || attr.normalized || attr.itemSize !== 3) {
      for (let i = 0; i < n; i++) {
        d[3 * i] += wt * attr.getX(i);
        d[3 * i + 1] += wt * attr.getY(i);
        d[3 * i + 2] += wt * attr.getZ(i);
      }
    } else {
      const a = attr.array;
      for (let k = 0; k < 3 * n; k++) d[k] += wt * a[k];
    }
  }
  let max = 0;
  const mag = new Float32Array(n);
  for (let i = 0; i < n; i++) {
    mag[i] = Math.hypot(d[3 * i], d[3 * i + 1], d[3 * i + 2]);
    if (mag[i] > max) max = mag[i];
  }
  state.heatMax = max;
  const scale = Math.max(max, 1e-4); // at rest everything is blue
  const color = geo.attributes.color;
  const c = new THREE.Color();
  for (let i = 0; i < n; i++) {
    const s = mag[i] / scale;
    c.setHSL((1 - s) * 0.66, 0.9, 0.5, THREE.SRGBColorSpace);
    color.setXYZ(i, c.r, c.g, c.b);
  }
  color.needsUpdate = true;
  $('heat-legend').textContent = `blue 0 → red ${(1000 * max).toFixed(2)} mm corrective displacement`;
}

function setHeat(on) {
  state.heat = on;
  const { mesh } = state;
  if (!mesh) return;
  const geo = mesh.geometry;
  if (on && !geo.attributes.color) {
    geo.setAttribute('color', new THREE.BufferAttribute(new Float32Array(geo.attributes.position.count * 3), 3));
  }
  for (const m of materials()) {
    m.vertexColors = on;
    if (m.color) {
      if (on) m.color.set(0xffffff);
      else m.color.copy(state.baseColor);
    }
    m.needsUpdate = true;
  }
  $('heat-legend').hidden = !on;
  applyState();
}

function materials() {
  const m = state.mesh.material;
  return Array.isArray(m) ? m : [m];
}

// ---- skinning with every influence set ----------------------------------------------------
// three.js skins with JOINTS_0/WEIGHTS_0 (4 influences); SMPL-family exports carry more in
// JOINTS_1/WEIGHTS_1... The extra sets become attributes skinIndexN/skinWeightN and the
// material's skinning chunks are replaced by ones that sum all of them. skinnedPosition() is
// the same sum on the CPU (morphs first, as in the shader), for the test hook and framing.
async function addInfluenceSets(gltf, mesh) {
  const assoc = gltf.parser.associations.get(mesh) || {};
  const prim = gltf.parser.json.meshes[assoc.meshes || 0].primitives[assoc.primitives || 0];
  const sets = [];
  if (prim.attributes.JOINTS_1 !== undefined) {
    // GLTFLoader rescales the first four weights to sum 1 (normalizeSkinWeights), which is wrong
    // when further sets carry the rest: put the file's own WEIGHTS_0 back.
    mesh.geometry.setAttribute('skinWeight', await rawAccessor(gltf.parser, prim.attributes.WEIGHTS_0));
  }
  for (let s = 1; prim.attributes[`JOINTS_${s}`] !== undefined; s++) {
    const j = await gltf.parser.getDependency('accessor', prim.attributes[`JOINTS_${s}`]);
    const w = await gltf.parser.getDependency('accessor', prim.attributes[`WEIGHTS_${s}`]);
    mesh.geometry.setAttribute(`skinIndex${s}`, j);
    mesh.geometry.setAttribute(`skinWeight${s}`, w);
    sets.push(s);
  }
  state.skinSets = [
    [mesh.geometry.attributes.skinIndex, mesh.geometry.attributes.skinWeight],
    ...sets.map((s) => [mesh.geometry.attributes[`skinIndex${s}`], mesh.geometry.attributes[`skinWeight${s}`]]),
  ];
  if (!sets.length) return 4;
  const c = ['x', 'y', 'z', 'w'];
  const decl = sets.map((s) => `attribute vec4 skinIndex${s};\nattribute vec4 skinWeight${s};`).join('\n');
  const posTerms = sets.flatMap((s) => c.map((k) => `\tskinned += getBoneMatrix( skinIndex${s}.${k} ) * skinVertex * skinWeight${s}.${k};`)).join('\n');
  const nrmTerms = sets.flatMap((s) => c.map((k) => `\tskinMatrix += skinWeight${s}.${k} * getBoneMatrix( skinIndex${s}.${k} );`)).join('\n');
  const skinning = THREE.ShaderChunk.skinning_vertex.replace('\ttransformed = (', `${posTerms}\n\ttransformed = (`);
  const skinnormal = THREE.ShaderChunk.skinnormal_vertex.replace('\tskinMatrix = bindMatrixInverse', `${nrmTerms}\n\tskinMatrix = bindMatrixInverse`);
  if (skinning === THREE.ShaderChunk.skinning_vertex || skinnormal === THREE.ShaderChunk.skinnormal_vertex) {
    throw new Error('three.js skinning chunks changed: cannot add the extra influence sets');
  }
  for (const m of materials()) {
    m.onBeforeCompile = (shader) => {
      shader.vertexShader = shader.vertexShader
        .replace('#include <skinning_pars_vertex>', `#include <skinning_pars_vertex>\n#ifdef USE_SKINNING\n${decl}\n#endif`)
        .replace('#include <skinning_vertex>', skinning)
        .replace('#include <skinnormal_vertex>', skinnormal);
    };
    m.customProgramCacheKey = () => `bodyport-skin-${sets.length}`;
    m.needsUpdate = true;
  }
  return 4 * (sets.length + 1);
}

/** An accessor's values straight from its buffer view (no caching, no rewriting). */
async function rawAccessor(parser, index) {
  const acc = parser.json.accessors[index];
  const Arrays = { 5126: Float32Array, 5121: Uint8Array, 5123: Uint16Array };
  const Ctor = Arrays[acc.componentType];
  const size = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 }[acc.type];
  const view = parser.json.bufferViews[acc.bufferView];
  if (!Ctor || acc.sparse || (view.byteStride && view.byteStride !== size * Ctor.BYTES_PER_ELEMENT)) {
    throw new Error(`accessor ${index}: unsupported layout for skin weights`);
  }
  // the whole buffer: a buffer view's ArrayBuffer is shared with the attributes made from it
  const buffer = await parser.getDependency('buffer', view.buffer);
  const offset = (view.byteOffset || 0) + (acc.byteOffset || 0);
  const array = new Ctor(buffer.slice(offset, offset + acc.count * size * Ctor.BYTES_PER_ELEMENT));
  return new THREE.BufferAttribute(array, size, Ctor !== Float32Array);
}

const _skinV = new THREE.Vector4();
const _term = new THREE.Vector4();
const _acc = new THREE.Vector4();
const _boneM = new THREE.Matrix4();
/** Morphed, skinned position of vertex i in the mesh's space, every influence set. */
function skinnedPosition(i, target) {
  const { mesh } = state;
  THREE.Mesh.prototype.getVertexPosition.call(mesh, i, target); // base + morph targets
  if (!mesh.isSkinnedMesh) return target;
  const sk = mesh.skeleton;
  _skinV.set(target.x, target.y, target.z, 1).applyMatrix4(mesh.bindMatrix);
  _acc.set(0, 0, 0, 0);
  for (const [idx, wt] of state.skinSets) {
    for (let c = 0; c < 4; c++) {
      const w = wt.getComponent(i, c);
      if (w === 0) continue;
      const b = idx.getComponent(i, c);
      _boneM.multiplyMatrices(sk.bones[b].matrixWorld, sk.boneInverses[b]);
      _acc.addScaledVector(_term.copy(_skinV).applyMatrix4(_boneM), w);
    }
  }
  return target.set(_acc.x, _acc.y, _acc.z).applyMatrix4(mesh.bindMatrixInverse);
}

// ---- joints --------------------------------------------------------------------------------
function rotvecOf(q) {
  // rotation vector of a unit quaternion (shortest arc)
  const s = q.w < 0 ? -1 : 1;
  const x = s * q.x, y = s * q.y, z = s * q.z, w = s * q.w;
  const sn = Math.hypot(x, y, z);
  if (sn < 1e-12) return [2 * x, 2 * y, 2 * z];
  const angle = 2 * Math.atan2(sn, w);
  return [(x / sn) * angle, (y / sn) * angle, (z / sn) * angle];
}

function quatOf(v) {
  const angle = Math.hypot(v[0], v[1], v[2]);
  const q = new THREE.Quaternion();
  if (angle < 1e-12) return q;
  return q.setFromAxisAngle(new THREE.Vector3(v[0] / angle, v[1] / angle, v[2] / angle), angle);
}

function showJoint() {
  const j = Number($('joint').value);
  if (!state.joints[j]) return;
  const v = rotvecOf(state.joints[j].quaternion);
  ['rx', 'ry', 'rz'].forEach((id, i) => {
    $(id).value = String(v[i]);
    $(`${id}-out`).textContent = Number($(id).value).toFixed(2);
  });
}

function onJointSlider() {
  const j = Number($('joint').value);
  const v = ['rx', 'ry', 'rz'].map((id) => {
    $(`${id}-out`).textContent = Number($(id).value).toFixed(2);
    return parseFloat($(id).value);
  });
  state.manual.set(j, quatOf(v));
  applyState();
}

// ---- clips ---------------------------------------------------------------------------------
function clipFps(clip) {
  // one LINEAR key per output frame: the frame rate is (keys - 1) / duration
  const track = clip.tracks.find((t) => t.times.length > 1);
  if (!track || !(clip.duration > 0)) return 0;
  return (track.times.length - 1) / (track.times[track.times.length - 1] - track.times[0]);
}

function selectClip(i) {
  const clip = state.gltf.animations[i];
  if (state.action) state.action.stop();
  state.clip = clip;
  state.clipFps = clipFps(clip);
  state.action = state.mixer.clipAction(clip);
  state.action.setLoop(THREE.LoopRepeat, Infinity);
  state.action.play();
  state.mixer.setTime(0);
  $('timeline').max = String(clip.duration);
  $('clip-fps').textContent = state.clipFps ? `${+state.clipFps.toFixed(3)} fps clip` : 'one key';
  applyState();
  showTime();
}

function clipTime() {
  return state.action ? state.action.time : 0;
}

function setTime(t) {
  if (!state.mixer) return;
  state.mixer.setTime(t);
  applyState();
  showTime();
}

function setPlaying(on) {
  state.playing = on && !!state.mixer;
  $('play').textContent = state.playing ? 'pause' : 'play';
}

function showTime() {
  if (!state.clip) return;
  const t = clipTime();
  const n = Math.round(state.clip.duration * state.clipFps) + 1;
  const f = state.clipFps ? Math.round(t * state.clipFps) : 0;
  $('frame').textContent = `frame ${f} / ${n} · ${t.toFixed(3)} s`;
  $('timeline').value = String(t);
}

// ---- morph sliders -------------------------------------------------------------------------
function morphSliders(meta, names) {
  const groups = [
    ['shape', meta.shape && meta.shape.targets],
    ['expression', meta.expression_targets],
    ['dmpl', meta.dmpl && meta.dmpl.targets],
  ];
  const box = $('morph-sliders');
  let any = false;
  for (const [kind, targets] of groups) {
    for (const { target, component } of targets || []) {
      any = true;
      const row = document.createElement('div');
      row.className = 'slider';
      row.innerHTML = `<span title="${kind}">${kind[0]}${component}</span>` +
        `<input type="range" min="-3" max="3" step="0.01" value="0" data-target="${target}" data-kind="${kind}" ` +
        `title="${names[target] || kind + ' ' + component}"><output>0</output>`;
      const input = row.querySelector('input');
      input.addEventListener('input', () => {
        state.morphOverride.set(target, parseFloat(input.value));
        row.querySelector('output').textContent = Number(input.value).toFixed(2);
        applyState();
      });
      box.appendChild(row);
    }
  }
  $('morphs').hidden = !any;
}

// ---- facts ---------------------------------------------------------------------------------
function showFacts(gltf, meta, facts) {
  const n = state.mesh.geometry.attributes.position.count;
  const targets = (state.mesh.morphTargetInfluences || []).length;
  const rows = [
    ['source', facts.source || ''],
    ['family', meta ? meta.family : '(no bodyport map)'],
    ['vertices', meta && meta.modelVertices !== n ? `${n} (model ${meta.modelVertices} + ${n - meta.modelVertices} seam copies)` : `${n}`],
    ['faces', `${(state.mesh.geometry.index ? state.mesh.geometry.index.count : n) / 3}`],
    ['joints', meta ? `${meta.joints.length}` : `${state.mesh.skeleton ? state.mesh.skeleton.bones.length : 0}`],
    ['influences', state.influences > 4 ? `${state.influences / 4} sets of 4 (all skinned, not only the first)` : 'one set of 4'],
    ['morph targets', `${targets}`],
    ['correctives', `${state.correctiveTargets.length}`],
    ['shape/expr/DMPL', meta ? `${(meta.shape && meta.shape.targets || []).length} / ${(meta.expression_targets || []).length} / ${(meta.dmpl && meta.dmpl.targets || []).length}` : ''],
    ['animations', gltf.animations.map((a) => `${a.name || 'clip'} (${a.duration.toFixed(2)} s)`).join(', ') || 'none'],
    ['size', `${(facts.bytes / 1e6).toFixed(2)} MB${facts.exported ? ' (exported in memory)' : ''}`],
  ];
  if (meta && meta.betas && meta.betas.some((b) => b !== 0)) rows.push(['betas (baked)', meta.betas.map((b) => +b.toFixed(3)).join(', ')]);
  $('facts').innerHTML = '';
  for (const [k, v] of rows) {
    const tr = document.createElement('tr');
    tr.innerHTML = '<td></td><td></td>';
    tr.children[0].textContent = k;
    tr.children[1].textContent = v;
    $('facts').appendChild(tr);
  }
  const warnings = [...(facts.warnings || [])];
  if (document.querySelectorAll('#morph-sliders input').length) {
    warnings.push('shape / expression / DMPL sliders move vertices only: glTF joints cannot follow a morph, so a body re-posed with non-zero weights is off by the joint shift (bake shapes into the export when joints must follow)');
  }
  $('warnings').innerHTML = '';
  for (const w of warnings) {
    const li = document.createElement('li');
    li.textContent = w;
    $('warnings').appendChild(li);
  }
  return warnings;
}

// ---- load ----------------------------------------------------------------------------------
async function load() {
  const facts = await (await fetch('/facts.json')).json();
  const gltf = await new GLTFLoader().loadAsync('/avatar.glb');
  state.gltf = gltf;
  const meshes = [];
  gltf.scene.traverse((o) => {
    if (o.isSkinnedMesh || o.isMesh) meshes.push(o);
  });
  const mesh = meshes.find((o) => o.isSkinnedMesh && o.userData.bodyport) || meshes.find((o) => o.isSkinnedMesh) || meshes[0];
  if (!mesh) throw new Error('the file has no mesh');
  state.mesh = mesh;
  mesh.frustumCulled = false; // the bind-pose bounds do not follow the pose
  const meta = mesh.userData.bodyport || null;
  state.meta = meta;
  for (const m of materials()) {
    if (m.color && !m.map) m.color.set(0xc8c2ba);
  }
  state.baseColor = materials()[0].color ? materials()[0].color.clone() : null;
  state.influences = mesh.isSkinnedMesh ? await addInfluenceSets(gltf, mesh) : 0;
  scene.add(gltf.scene);

  const names = (gltf.parser.json.meshes[0].extras || {}).targetNames || [];
  if (meta) {
    state.joints = jointObjects(gltf, meta.jointNodes);
    state.correctiveTargets = correctiveTargets(meta.correctives);
    meta.joints.forEach((name, j) => {
      const o = document.createElement('option');
      o.value = String(j);
      o.textContent = `${j} ${name}`;
      $('joint').appendChild(o);
    });
    morphSliders(meta, names);
  } else {
    state.joints = mesh.skeleton ? mesh.skeleton.bones : [];
    state.joints.forEach((b, j) => {
      const o = document.createElement('option');
      o.value = String(j);
      o.textContent = `${j} ${b.name}`;
      $('joint').appendChild(o);
    });
    $('correctives').disabled = true;
  }
  if (!state.joints.length) $('posing').hidden = true;
  if (!state.correctiveTargets.length) {
    $('correctives').disabled = true;
    $('heatmap').disabled = true;
  }

  const helper = new THREE.SkeletonHelper(gltf.scene);
  helper.visible = false;
  scene.add(helper);
  $('skeleton').addEventListener('change', () => (helper.visible = $('skeleton').checked));
  $('correctives').addEventListener('change', () => {
    state.live = $('correctives').checked;
    applyState();
  });
  $('heatmap').addEventListener('change', () => setHeat($('heatmap').checked));
  $('joint').addEventListener('change', showJoint);
  for (const id of ['rx', 'ry', 'rz']) $(id).addEventListener('input', onJointSlider);
  $('reset-joint').addEventListener('click', () => {
    const j = Number($('joint').value);
    state.manual.delete(j);
    state.joints[j].quaternion.identity();
    if (state.mixer) state.mixer.update(0);
    applyState();
    showJoint();
  });
  $('reset-all').addEventListener('click', () => {
    state.manual.clear();
    for (const b of state.joints) b.quaternion.identity();
    if (state.mixer) state.mixer.update(0);
    applyState();
    showJoint();
  });
  $('reset-morphs').addEventListener('click', () => {
    state.morphOverride.clear();
    const w = state.mesh.morphTargetInfluences || [];
    for (const input of document.querySelectorAll('#morph-sliders input')) {
      input.value = '0';
      input.nextElementSibling.textContent = '0.00';
      w[Number(input.dataset.target)] = 0;
    }
    if (state.mixer) state.mixer.update(0);
    applyState();
  });

  if (gltf.animations.length) {
    state.mixer = new THREE.AnimationMixer(gltf.scene);
    gltf.animations.forEach((a, i) => {
      const o = document.createElement('option');
      o.value = String(i);
      o.textContent = a.name || `clip ${i}`;
      $('clip').appendChild(o);
    });
    $('playback').hidden = false;
    $('clip').addEventListener('change', () => selectClip(Number($('clip').value)));
    $('play').addEventListener('click', () => setPlaying(!state.playing));
    $('speed').addEventListener('change', () => (state.speed = parseFloat($('speed').value)));
    $('timeline').addEventListener('input', () => {
      setPlaying(false);
      setTime(parseFloat($('timeline').value));
    });
    selectClip(0);
    setPlaying(true);
  }

  applyState();
  frameCamera();
  showJoint();
  const warnings = showFacts(gltf, meta, facts);
  setStatus(`${meta ? meta.family : 'glTF'} · ${state.correctiveTargets.length} correctives driven live`);
  return { facts, warnings };
}

function frameCamera() {
  // the body as it stands now; "follow" keeps a walking clip in view
  const box = new THREE.Box3();
  const v = new THREE.Vector3();
  const n = state.mesh.geometry.attributes.position.count;
  for (let i = 0; i < n; i += Math.max(1, Math.floor(n / 4000))) {
    skinnedPosition(i, v);
    box.expandByPoint(v.applyMatrix4(state.mesh.matrixWorld));
  }
  const c = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3()).length() || 1;
  grid.position.y = box.min.y;
  controls.target.copy(c);
  camera.position.set(c.x + 0.35 * size, c.y + 0.15 * size, c.z + 1.6 * size);
  camera.near = size / 100;
  camera.far = size * 100;
  camera.updateProjectionMatrix();
  controls.update();
}

// ---- render loop ---------------------------------------------------------------------------
let last = performance.now();
let frames = 0;
let fpsClock = last;
function loop(now) {
  const dt = Math.min(0.1, (now - last) / 1000);
  last = now;
  if (state.mesh) step(dt);
  controls.update();
  renderer.render(scene, camera);
  frames++;
  if (now - fpsClock > 1000) {
    $('render-fps').textContent = `${Math.round((frames * 1000) / (now - fpsClock))} fps render`;
    if (state.live && state.drives && state.correctiveTargets.length) {
      $('drive-ms').textContent = `corrective update ${(state.driveMs / state.drives).toFixed(3)} ms (mean of ${state.drives})`;
    }
    state.driveMs = 0;
    state.drives = 0;
    frames = 0;
    fpsClock = now;
  }
  requestAnimationFrame(loop);
}

// ---- test hook -----------------------------------------------------------------------------
function positions() {
  applyState();
  const { mesh } = state;
  const n = state.meta ? state.meta.modelVertices : mesh.geometry.attributes.position.count;
  const out = new Array(3 * n);
  const v = new THREE.Vector3();
  for (let i = 0; i < n; i++) {
    skinnedPosition(i, v); // morphs, then skinning with every influence set, as the shader does
    v.applyMatrix4(mesh.matrixWorld);
    out[3 * i] = v.x;
    out[3 * i + 1] = v.y;
    out[3 * i + 2] = v.z;
  }
  return out;
}

const ready = load().then(
  (info) => {
    window.__bodyport.ready = true;
    return info;
  },
  (e) => {
    setStatus(`error: ${e.message || e}`, true);
    window.__bodyport.error = String(e && e.stack ? e.stack : e);
    throw e;
  },
);

window.__bodyport = {
  ready: false,
  error: null,
  loaded: () => ready,
  /** Skinned, morphed positions of the model's vertices (flat x, y, z), scene axes. */
  positions,
  /** Pause and put the clip's clock at t seconds. */
  setTime: (t) => {
    setPlaying(false);
    setTime(t);
    return clipTime();
  },
  /** Advance the clock by dt seconds as playback does (times speed), playing or not. */
  advance: (dt) => {
    const was = state.playing;
    setPlaying(true);
    step(dt);
    setPlaying(was);
    return clipTime();
  },
  pause: () => setPlaying(false),
  state: () => ({
    time: clipTime(),
    fps: state.clipFps,
    playing: state.playing,
    speed: state.speed,
    frameText: $('frame').textContent,
    live: state.live,
    heat: state.heat,
    heatMax: state.heatMax,
    correctives: state.correctiveTargets.length,
    manual: [...state.manual.keys()],
    weights: Array.from(state.mesh.morphTargetInfluences || []),
  }),
  /** Mean ms of one corrective update over n calls (the driver only). */
  timeDrive: (n = 200) => {
    const { mesh, meta } = state;
    const t0 = performance.now();
    for (let i = 0; i < n; i++) updateCorrectives(mesh, meta.correctives, state.joints);
    return (performance.now() - t0) / n;
  },
  /** Mean ms of one rendered frame over n frames (drive + GPU draw, waits for completion). */
  timeFrame: (n = 20) => {
    const gl = renderer.getContext();
    const px = new Uint8Array(4);
    const t0 = performance.now();
    for (let i = 0; i < n; i++) {
      applyState();
      renderer.render(scene, camera);
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
    }
    return (performance.now() - t0) / n;
  },
  /** Screen rectangle (CSS pixels, page coordinates) of the body's skinned vertices. */
  screenBox: () => {
    applyState();
    const r = renderer.domElement.getBoundingClientRect();
    const v = new THREE.Vector3();
    const n = state.mesh.geometry.attributes.position.count;
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    for (let i = 0; i < n; i++) {
      skinnedPosition(i, v);
      v.applyMatrix4(state.mesh.matrixWorld).project(camera);
      const x = r.left + ((v.x + 1) / 2) * r.width;
      const y = r.top + ((1 - v.y) / 2) * r.height;
      x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
    }
    return { x: x0, y: y0, width: x1 - x0, height: y1 - y0, background: BACKGROUND };
  },
  render: () => {
    applyState();
    renderer.render(scene, camera);
  },
};

requestAnimationFrame(loop);
