// `bodyport view` in a real browser (Debian's headless Chromium, WebGL through SwiftShader): the
// page's skinned, morphed vertices against `bodyport pose`, playback against `pose --motion --fps`,
// a screenshot that is not blank, and the server's contract (loopback only, 404s, Ctrl-C, bad
// input before serving). Run through tests/browser/run.sh.
import assert from 'node:assert/strict';
import fs from 'node:fs';
import net from 'node:net';
import os from 'node:os';
import path from 'node:path';
import { after, before, describe, test } from 'node:test';

import {
  BIN, FX, REPO, WORK, assertClose, bodyport, decodePng, launch, maxAbs, pose, poseBySliders,
  positions, startView, tolerance, viewFails, writePose,
} from './harness.mjs';

const SHOTS = process.env.BODYPORT_VIEW_SHOTS || WORK; // where screenshots go (docs/ when refreshed by hand)
let browser;
before(async () => {
  browser = await launch();
});
after(async () => {
  if (browser) await browser.close();
});

/** The family's common inputs, given to `view` and to its `pose` reference alike. The DMPL
 *  components are morph targets (sliders); their coefficients stay at the bind values, because a
 *  glTF skeleton cannot follow morphs: re-posing a file baked with other DMPL coefficients moves
 *  joints by millimetres in any runtime (the node translations hold R·d_k for the file's pose). */
const SMPLH = [FX.smplh, '--dmpl', FX.dmpl, `--betas=${FX.betas.join(',')}`];
const SMPLH_FLAT = [FX.smplh_flat, ...SMPLH.slice(1)]; // the same model with posedirs = 0

// --------------------------------------------------------------------------------------------
describe('SMPL-H + DMPL export, posed through the joint sliders', () => {
  let view, page, theta;
  const JOINTS = { 0: [0.3, -0.4, 0.2], 1: [-0.9, 0.2, 0.35], 4: [1.4, 0, -0.1], 16: [0.2, -0.6, -1.1], 18: [0.1, -1.8, 0.3], 40: [0, 0, 1.2] };
  before(async () => {
    view = await startView(SMPLH);
    page = await browser.open(view.url);
    const n = await page.evaluate(() => document.querySelectorAll('#joint option').length);
    assert.equal(n, 52, 'SMPL-H has 52 joints in the picker');
    theta = await poseBySliders(page, n, JOINTS);
  });
  after(async () => {
    await view.stop();
  });

  test('the sliders set the joints (values as the page sanitised them)', () => {
    assert.deepEqual(theta.slice(12, 15), [1.4, 0, -0.1]);
    assert.equal(theta.filter((x) => x !== 0).length, 15);
  });

  test('skinned, morphed vertices equal `bodyport pose` for the same θ', async () => {
    const file = writePose(path.join(WORK, 'smplh-theta.npy'), theta);
    const [ref] = pose([...SMPLH, '--pose', file]);
    const got = await positions(page);
    assert.equal(got.length, ref.length);
    assertClose(got, ref, 'page vs bodyport pose (SMPL-H + DMPL, live correctives)');
  });

  test('with correctives off, the difference equals the corrective displacement', async () => {
    const file = path.join(WORK, 'smplh-theta.npy');
    const [ref] = pose([...SMPLH, '--pose', file]);
    const [flat] = pose([...SMPLH_FLAT, '--pose', file]); // same model, posedirs = 0
    const on = await positions(page);
    await page.uncheck('#correctives');
    const off = await positions(page);
    await page.check('#correctives');
    assertClose(off, flat, 'page with correctives off vs bodyport pose without posedirs');
    const diff = on.map((x, i) => x - off[i]);
    const disp = ref.map((x, i) => x - flat[i]);
    assertClose(diff, disp, 'page on - off vs the corrective displacement');
    // the case can fail: the correctives of this pose are far above the tolerance
    assert.ok(maxAbs(disp, new Float64Array(disp.length)).max > 100 * tolerance(), 'the pose moves the correctives');
    const back = await positions(page);
    assertClose(back, ref, 'page with correctives back on');
  });

  test('heat map colours by corrective displacement, zero at rest', async () => {
    await page.check('#heatmap');
    const posed = await page.evaluate(() => window.__bodyport.state().heatMax);
    assert.ok(posed > tolerance('significant_m'), `heat map maximum ${posed} m in the pose`);
    await page.screenshot({ path: path.join(SHOTS, 'view-heatmap.png') });
    await page.click('#reset-all');
    const rest = await page.evaluate(() => window.__bodyport.state().heatMax);
    assert.equal(rest, 0);
    await page.uncheck('#heatmap');
  });

  test('DMPL sliders are present, one per component, and set the DMPL weights', async () => {
    const kinds = await page.evaluate(() => [...document.querySelectorAll('#morph-sliders input')].map((i) => i.dataset.kind));
    assert.deepEqual(kinds, new Array(8).fill('dmpl'));
    await page.click('#reset-all'); // rest pose: joints do not matter, the comparison is exact
    const coeffs = await page.evaluate((c) => [...document.querySelectorAll('#morph-sliders input')].map((el, i) => {
      el.value = String(c[i]);
      el.dispatchEvent(new Event('input', { bubbles: true }));
      return parseFloat(el.value);
    }), FX.dmpl_coeffs);
    const [ref] = pose([...SMPLH, `--dmpl-coeffs=${coeffs.join(',')}`]);
    assertClose(await positions(page), ref, 'page with DMPL sliders vs bodyport pose --dmpl-coeffs');
    await page.click('#reset-morphs');
    const [rest] = pose(SMPLH);
    assertClose(await positions(page), rest, 'page after resetting the sliders vs the rest pose');
  });

  test('the file facts name the family, counts and targets', async () => {
    const text = await page.evaluate(() => document.getElementById('facts').textContent);
    for (const s of ['SMPL-H', 'vertices6890', 'joints52', 'correctives459', 'exported in memory']) {
      assert.ok(text.replace(/\s+/g, '').includes(s.replace(/\s+/g, '')), `facts lack "${s}": ${text}`);
    }
  });

  test('the page logged no error', () => {
    assert.deepEqual(browser.errors, []);
  });
});

// --------------------------------------------------------------------------------------------
describe('clip playback', () => {
  let view, page, ref;
  const FPS = 30;
  before(async () => {
    const common = [FX.smplh, '--dmpl', FX.dmpl, '--motion', FX.clip, '--fps', FPS];
    // the clip is AMASS-style (Z-up, detected): keep the page in the model's axes, as `pose` writes
    view = await startView([...common, '--world-up', 'y']);
    page = await browser.open(view.url);
    ref = pose(common);
  });
  after(async () => {
    await view.stop();
  });

  test('the clip frame rate and frame count are shown', async () => {
    const s = await page.evaluate(() => window.__bodyport.state());
    assert.ok(Math.abs(s.fps - FPS) < tolerance('f32_rel') * FPS, `clip fps ${s.fps}`);
    const text = await page.evaluate(() => document.getElementById('clip-fps').textContent);
    assert.match(text, /^30 fps/);
  });

  test('positions at t equal `bodyport pose --motion --fps` at that frame', async () => {
    assert.ok(ref.length >= 6, `reference frames ${ref.length}`);
    for (const k of [0, 1, 3, ref.length - 2]) {
      await page.evaluate((t) => window.__bodyport.setTime(t), k / FPS);
      assertClose(await positions(page), ref[k], `page at t = ${k}/${FPS} s vs pose frame ${k}`);
      const text = await page.evaluate(() => window.__bodyport.state().frameText);
      assert.match(text, new RegExp(`^frame ${k} / ${ref.length}`));
    }
  });

  test('the clock advances by dt times the speed', async () => {
    await page.evaluate(() => window.__bodyport.setTime(0));
    await page.evaluate((dt) => window.__bodyport.advance(dt), 2 / FPS);
    assertClose(await positions(page), ref[2], 'page after advancing 2 frames at 1x');
    await page.selectOption('#speed', '2');
    await page.evaluate((dt) => window.__bodyport.advance(dt), 1 / FPS);
    assertClose(await positions(page), ref[4], 'page after advancing 1 frame at 2x');
    await page.selectOption('#speed', '1');
  });

  test('play / pause button', async () => {
    await page.click('#play');
    const a = await page.evaluate(() => window.__bodyport.state());
    await page.click('#play');
    const b = await page.evaluate(() => window.__bodyport.state());
    assert.notEqual(a.playing, b.playing);
  });
});

// --------------------------------------------------------------------------------------------
describe('the bundled MakeHuman sample', () => {
  let view, page;
  const JOINTS = { 1: [0.2, 0.1, -0.3], 3: [0.4, 0, 0.2], 9: [-0.3, 0.5, 0.8], 11: [0.2, -0.2, 1.1], 30: [1.0, 0, 0] };
  before(async () => {
    view = await startView([]); // no model: the sample, exported in memory
    page = await browser.open(view.url);
  });
  after(async () => {
    await view.stop();
  });

  test('posed through the sliders, vertices equal `bodyport pose` (6 influences, all skinned)', async () => {
    const n = await page.evaluate(() => document.querySelectorAll('#joint option').length);
    assert.equal(n, 53);
    const theta = await poseBySliders(page, n, JOINTS);
    const [ref] = pose(['--pose', writePose(path.join(WORK, 'mh-theta.npy'), theta)]);
    assertClose(await positions(page), ref, 'page vs bodyport pose (MakeHuman sample)');
  });

  test('the page renders through WebGL 2 (SwiftShader in headless Chromium)', async () => {
    const r = await page.evaluate(() => {
      const gl = document.querySelector('#view canvas').getContext('webgl2');
      const ext = gl && gl.getExtension('WEBGL_debug_renderer_info');
      return gl ? String(gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER)) : null;
    });
    assert.ok(r, 'no WebGL 2 context on the page canvas');
    assert.match(r, /SwiftShader/i, `renderer ${r}`);
  });

  test('a screenshot is not blank: the body differs from the background in its box', async () => {
    await page.evaluate(() => window.__bodyport.render());
    const shot = path.join(SHOTS, 'view-makehuman.png');
    await page.screenshot({ path: shot });
    const box = await page.evaluate(() => window.__bodyport.screenBox());
    const img = decodePng(fs.readFileSync(shot));
    const bg = [(box.background >> 16) & 255, (box.background >> 8) & 255, box.background & 255];
    let inside = 0, differ = 0;
    for (let y = Math.max(0, Math.floor(box.y)); y < Math.min(img.height, box.y + box.height); y++) {
      for (let x = Math.max(0, Math.floor(box.x)); x < Math.min(img.width, box.x + box.width); x++) {
        const i = 4 * (y * img.width + x);
        inside++;
        if (Math.abs(img.rgba[i] - bg[0]) + Math.abs(img.rgba[i + 1] - bg[1]) + Math.abs(img.rgba[i + 2] - bg[2]) > 30) differ++;
      }
    }
    assert.ok(box.width > 50 && box.height > 200, `the body's box on screen: ${JSON.stringify(box)}`);
    assert.ok(differ > 0.2 * inside, `${differ} of ${inside} pixels in the body's box differ from the background`);
  });

  test('the page logged no error', () => {
    assert.deepEqual(browser.errors, []);
  });
});

// --------------------------------------------------------------------------------------------
function http(port, request, host = '127.0.0.1') {
  return new Promise((ok, fail) => {
    const s = net.connect(port, host);
    const chunks = [];
    s.on('data', (d) => chunks.push(d));
    s.on('end', () => {
      const b = Buffer.concat(chunks);
      const cut = b.indexOf('\r\n\r\n');
      ok({ status: Number(/^HTTP\/1\.1 (\d+)/.exec(b.toString('latin1', 0, 20))[1]), head: b.subarray(0, cut).toString('latin1'), body: b.subarray(cut + 4) });
    });
    s.on('error', fail);
    s.write(request);
  });
}
const get = (port, p, host = `127.0.0.1:${port}`) => http(port, `GET ${p} HTTP/1.1\r\nHost: ${host}\r\n\r\n`);

function listeners(port) {
  // local addresses of listening sockets (state 0A) on `port`, from /proc/net/tcp{,6}
  const out = [];
  for (const f of ['/proc/net/tcp', '/proc/net/tcp6']) {
    if (!fs.existsSync(f)) continue;
    for (const line of fs.readFileSync(f, 'utf8').split('\n').slice(1)) {
      const c = line.trim().split(/\s+/);
      if (c.length < 4 || c[3] !== '0A') continue;
      const [addr, p] = c[1].split(':');
      if (parseInt(p, 16) === port) out.push(addr);
    }
  }
  return out;
}

describe('the server', () => {
  let view, glb;
  before(async () => {
    glb = path.join(WORK, 'sample.glb');
    bodyport(['export', '-o', glb]);
    view = await startView([glb]);
  });
  after(async () => {
    await view.stop();
  });

  test('binds 127.0.0.1 only', async () => {
    assert.deepEqual(listeners(view.port), ['0100007F'], 'one listening socket, on 127.0.0.1');
    const other = Object.values(os.networkInterfaces()).flat().filter((a) => a && !a.internal && a.family === 'IPv4');
    for (const a of other) {
      await assert.rejects(http(view.port, 'GET / HTTP/1.1\r\n\r\n', a.address), /ECONNREFUSED/, `reachable on ${a.address}`);
    }
  });

  test('serves the page, its modules and the given file as it is', async () => {
    const page = await get(view.port, '/');
    assert.equal(page.status, 200);
    assert.match(page.body.toString(), /importmap/);
    for (const p of ['/viewer.js', '/three-corrective-driver.js', '/vendor/three/build/three.module.js', '/vendor/three/LICENSE']) {
      assert.equal((await get(view.port, p)).status, 200, p);
    }
    const driver = await get(view.port, '/three-corrective-driver.js');
    assert.deepEqual(driver.body, fs.readFileSync(path.join(REPO, 'docs/three-corrective-driver.js')), 'the one driver, as in docs/');
    const avatar = await get(view.port, '/avatar.glb');
    assert.equal(avatar.status, 200);
    assert.deepEqual(avatar.body, fs.readFileSync(glb));
  });

  test('404 for every other path, including /../', async () => {
    for (const p of ['/../Cargo.toml', '/../../etc/passwd', '/..%2fCargo.toml', '/%2e%2e/Cargo.toml', '/vendor/../viewer.js',
      '/vendor/three/../../../Cargo.toml', '/avatar.glb/..', '/Cargo.toml', '/src/view/mod.rs', '/index.html',
      '/vendor/three/package.json', '/' + path.basename(glb), glb, '/favicon.ico']) {
      const r = await get(view.port, p);
      assert.equal(r.status, 404, `${p}: ${r.status}`);
    }
    assert.equal((await http(view.port, 'POST / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 0\r\n\r\n')).status, 405);
    assert.equal((await get(view.port, '/', 'attacker.example')).status, 403, 'a foreign Host header (DNS rebinding)');
  });

  test('Ctrl-C ends it promptly, even with a client connected', async () => {
    const v = await startView([glb]);
    const idle = net.connect(v.port, '127.0.0.1'); // a client that never finishes its request
    idle.on('error', () => {});
    await new Promise((ok) => idle.once('connect', ok));
    idle.write('GET / HTTP/1.1\r\n');
    const t0 = Date.now();
    v.proc.kill('SIGINT');
    const exit = await Promise.race([v.exited, new Promise((ok) => setTimeout(() => ok('hung'), 5000))]);
    idle.destroy();
    assert.notEqual(exit, 'hung', 'bodyport view still running 5 s after SIGINT');
    assert.ok(exit.signal === 'SIGINT' || exit.code !== 0, `exit ${JSON.stringify(exit)} after ${Date.now() - t0} ms`);
    await assert.rejects(get(v.port, '/'), /ECONNREFUSED/);
  });

  test('without --no-open and no browser to open, it still serves (and says so)', async () => {
    const v = await startView([glb], { open: true, env: { ...process.env, PATH: path.join(WORK, 'no-such-bin') } });
    assert.equal((await get(v.port, '/')).status, 200);
    await new Promise((ok) => setTimeout(ok, 200));
    assert.match(v.stderr(), /could not open a browser/);
    await v.stop();
  });

  test('--port: that port, or a clear error when it is taken', async () => {
    const probe = net.createServer();
    await new Promise((ok) => probe.listen(0, '127.0.0.1', ok));
    const port = probe.address().port;
    const r = viewFails([glb, '--port', port]);
    assert.notEqual(r.status, 0);
    assert.match(r.stderr, new RegExp(`127\\.0\\.0\\.1:${port}.*(--port|in use)`, 's'));
    assert.doesNotMatch(r.stdout, /http:/);
    await new Promise((ok) => probe.close(ok));
    const v = await startView([glb, '--port', port]);
    assert.equal(v.port, port);
    assert.equal((await get(port, '/')).status, 200);
    await v.stop();
  });
});

// --------------------------------------------------------------------------------------------
describe('bad input is an error before the server starts', () => {
  const cases = () => {
    const text = path.join(WORK, 'not-gltf.glb');
    fs.writeFileSync(text, 'hello, this is not a glTF file\n');
    const truncated = path.join(WORK, 'truncated.glb');
    fs.writeFileSync(truncated, fs.readFileSync(path.join(WORK, 'sample.glb')).subarray(0, 200));
    const side = path.join(WORK, 'side.gltf');
    fs.writeFileSync(side, JSON.stringify({ asset: { version: '2.0' }, buffers: [{ uri: 'side.bin', byteLength: 4 }] }));
    const notes = path.join(WORK, 'notes.txt');
    fs.writeFileSync(notes, 'x');
    return [
      ['a missing glb', [path.join(WORK, 'missing.glb')], /missing\.glb/],
      ['a missing model', [path.join(WORK, 'missing.npz')], /missing\.npz/],
      ['a text file named .glb', [text], /not-gltf\.glb.*glTF/s],
      ['a truncated glb', [truncated], /truncated\.glb/],
      ['a .gltf with a side file', [side], /side\.gltf.*side file/s],
      ['a file that is neither glTF nor a model', [notes], /notes\.txt/],
      ['model inputs with a glb', [path.join(WORK, 'sample.glb'), '--betas', '1'], /--betas/],
      ['a bad model input', [FX.smplh, '--betas', 'x'], /betas/],
    ];
  };
  test('each one exits non-zero with a message naming it, and never prints a URL', () => {
    if (!fs.existsSync(path.join(WORK, 'sample.glb'))) bodyport(['export', '-o', path.join(WORK, 'sample.glb')]);
    for (const [what, args, pattern] of cases()) {
      const r = viewFails(args);
      assert.notEqual(r.status, 0, `${what}: exit ${r.status}`);
      assert.match(r.stderr, pattern, `${what}: ${r.stderr}`);
      assert.match(r.stderr, /^error: /m, `${what}: one error line`);
      assert.doesNotMatch(r.stdout + r.stderr, /http:\/\//, `${what}: printed a URL`);
      assert.doesNotMatch(r.stderr, /panicked/, `${what}: panic`);
    }
  });
});

test('the binary under test exists', () => {
  assert.ok(fs.existsSync(BIN), BIN);
});
