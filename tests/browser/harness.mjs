// Shared pieces of the browser suite: the bodyport binary, `bodyport view` as a child process,
// headless Chromium through playwright-core, .npy files, PNG pixels and the shared tolerance.
import assert from 'node:assert/strict';
import { spawn, spawnSync } from 'node:child_process';
import fs from 'node:fs';
import { createRequire } from 'node:module';
import os from 'node:os';
import path from 'node:path';
import zlib from 'node:zlib';

export const REPO = path.resolve(path.dirname(new URL(import.meta.url).pathname), '../..');

function need(name, what) {
  const v = process.env[name];
  if (!v) throw new Error(`${name} is not set (${what}); run tests/browser/run.sh`);
  return v;
}

export const BIN = process.env.BODYPORT_BIN || path.join(REPO, 'target/release/bodyport');
export const WORK = need('BODYPORT_BROWSER_WORK', 'the fixture folder made by prepare.py');
export const FX = JSON.parse(fs.readFileSync(path.join(WORK, 'manifest.json'), 'utf8'));

/** Tolerance `key` of the one shared table, tests/tolerances.json. */
export function tolerance(key = 'vertex_m') {
  const table = JSON.parse(fs.readFileSync(path.join(REPO, 'tests/tolerances.json'), 'utf8'));
  if (!(key in table)) throw new Error(`tests/tolerances.json has no tolerance ${key} (have ${Object.keys(table)})`);
  return Number(table[key]);
}

/** Largest |a - b| and its index. */
export function maxAbs(a, b) {
  assert.equal(a.length, b.length, `length ${a.length} != ${b.length}`);
  let m = 0, at = -1;
  for (let i = 0; i < a.length; i++) {
    const d = Math.abs(a[i] - b[i]);
    if (!(d <= m)) { m = d; at = i; } // NaN counts as the worst
  }
  return { max: m, at };
}

export function assertClose(actual, expected, what, key = 'vertex_m') {
  const tol = tolerance(key);
  const { max, at } = maxAbs(actual, expected);
  assert.ok(max <= tol, `${what}: max |error| ${max} m at vertex ${Math.floor(at / 3)} > ${tol} (${key})`);
  return max;
}

// ---- bodyport ------------------------------------------------------------------------------
export function bodyport(args, what = 'bodyport') {
  const r = spawnSync(BIN, args.map(String), { encoding: 'utf8', stdio: ['ignore', 'pipe', 'pipe'], timeout: 300000 });
  if (r.status !== 0) throw new Error(`${what} failed (${r.status}): ${BIN} ${args.join(' ')}\n${r.stdout}\n${r.stderr}`);
  return r;
}

let refCounter = 0;
/** `bodyport pose ARGS -o ref.npy` as a flat Float32Array per frame. */
export function pose(args) {
  const out = path.join(WORK, `ref-${process.pid}-${refCounter++}.npy`);
  bodyport(['pose', ...args, '-o', out], 'bodyport pose');
  const a = readNpy(out);
  const [f, v] = a.shape;
  return Array.from({ length: f }, (_, i) => a.data.subarray(i * v * 3, (i + 1) * v * 3));
}

/** Axis-angle pose file (1, K*3) float64. */
export function writePose(file, theta) {
  writeNpy(file, Float64Array.from(theta), [1, theta.length]);
  return file;
}

// ---- .npy ----------------------------------------------------------------------------------
export function readNpy(file) {
  const b = fs.readFileSync(file);
  assert.equal(b.subarray(0, 6).toString('latin1'), '\x93NUMPY', `${file}: not .npy`);
  const hlen = b[6] === 1 ? b.readUInt16LE(8) : b.readUInt32LE(8);
  const start = b[6] === 1 ? 10 : 12;
  const header = b.subarray(start, start + hlen).toString('latin1');
  const descr = /'descr':\s*'([^']+)'/.exec(header)[1];
  const shape = /'shape':\s*\(([^)]*)\)/.exec(header)[1].split(',').map((s) => s.trim()).filter(Boolean).map(Number);
  const body = b.subarray(start + hlen);
  const copy = body.buffer.slice(body.byteOffset, body.byteOffset + body.byteLength);
  const data = descr === '<f4' ? new Float32Array(copy) : descr === '<f8' ? new Float64Array(copy) : null;
  if (!data) throw new Error(`${file}: dtype ${descr}`);
  return { shape, data };
}

export function writeNpy(file, data, shape) {
  let header = `{'descr': '<f8', 'fortran_order': False, 'shape': (${shape.join(', ')},), }`;
  header += ' '.repeat((64 - ((10 + header.length + 1) % 64)) % 64) + '\n';
  const head = Buffer.alloc(10);
  head.write('\x93NUMPY', 0, 'latin1');
  head[6] = 1;
  head.writeUInt16LE(header.length, 8);
  fs.writeFileSync(file, Buffer.concat([head, Buffer.from(header, 'latin1'), Buffer.from(data.buffer, data.byteOffset, data.byteLength)]));
}

// ---- bodyport view as a child process ------------------------------------------------------
/** Starts `bodyport view --no-open ARGS`; resolves once it printed its URL. */
export function startView(args, { timeoutMs = 240000, open = false, env = process.env } = {}) {
  return new Promise((resolve, reject) => {
    const flags = open ? [] : ['--no-open'];
    const proc = spawn(BIN, ['view', ...flags, ...args.map(String)], { stdio: ['ignore', 'pipe', 'pipe'], env });
    let out = '', err = '';
    const timer = setTimeout(() => {
      proc.kill('SIGKILL');
      reject(new Error(`bodyport view printed no URL within ${timeoutMs} ms\n${out}\n${err}`));
    }, timeoutMs);
    proc.stderr.on('data', (d) => (err += d));
    proc.stdout.on('data', (d) => {
      out += d;
      const m = /(http:\/\/127\.0\.0\.1:(\d+)\/)/.exec(out);
      if (m) {
        clearTimeout(timer);
        const exited = new Promise((ok) => proc.once('exit', (code, signal) => ok({ code, signal })));
        resolve({
          proc, url: m[1], port: Number(m[2]), stdout: () => out, stderr: () => err, exited,
          stop: async () => {
            if (proc.exitCode === null && proc.signalCode === null) proc.kill('SIGINT');
            return exited;
          },
        });
      }
    });
    proc.once('exit', (code, signal) => {
      clearTimeout(timer);
      reject(new Error(`bodyport view exited (${code ?? signal}) before printing a URL\n${out}\n${err}`));
    });
  });
}

/** Runs `bodyport view --no-open ARGS` expecting it to fail before serving. */
export function viewFails(args) {
  const r = spawnSync(BIN, ['view', '--no-open', ...args.map(String)], { encoding: 'utf8', timeout: 120000, stdio: ['ignore', 'pipe', 'pipe'] });
  return r;
}

// ---- the browser ---------------------------------------------------------------------------
export const CHROMIUM_ARGS = [
  '--no-sandbox',
  '--use-gl=angle',
  '--use-angle=swiftshader',
  '--enable-unsafe-swiftshader',
  '--disable-background-networking',
  '--disable-component-update',
  '--disable-sync',
  '--disable-default-apps',
  '--no-first-run',
  '--no-default-browser-check',
];

export async function launch() {
  const modules = need('BODYPORT_BROWSER_NODE', 'playwright-core installed by setup.sh');
  const { chromium } = createRequire(path.join(modules, 'playwright-core', 'package.json'))('playwright-core');
  const executablePath = process.env.BODYPORT_CHROMIUM || '/usr/bin/chromium';
  if (!fs.existsSync(executablePath)) throw new Error(`${executablePath} missing; run tests/browser/setup.sh`);
  const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'bodyport-chromium-'));
  const ctx = await chromium.launchPersistentContext(profile, {
    executablePath,
    headless: true,
    args: CHROMIUM_ARGS,
    viewport: { width: 1100, height: 760 },
    deviceScaleFactor: 1,
  });
  const errors = [];
  const open = async (url) => {
    const page = await ctx.newPage();
    page.on('pageerror', (e) => errors.push(e.message));
    page.on('console', (m) => { if (m.type() === 'error') errors.push(m.text()); });
    // generous bounds: liveness on a loaded 2-core machine, not a speed check
    page.setDefaultTimeout(180000);
    page.setDefaultNavigationTimeout(180000);
    await page.goto(url, { waitUntil: 'domcontentloaded' });
    await page.waitForFunction(() => window.__bodyport && (window.__bodyport.ready || window.__bodyport.error), null, { timeout: 180000 });
    const err = await page.evaluate(() => window.__bodyport.error);
    if (err) throw new Error(`the page failed to load the avatar: ${err}`);
    return page;
  };
  const close = async () => {
    await ctx.close();
    fs.rmSync(profile, { recursive: true, force: true });
  };
  return { ctx, open, close, errors };
}

/** Poses joints through the page's controls as a user would: picks each joint in the select, sets
 *  the three range inputs and dispatches their input events. Returns θ as the page applied it. */
export async function poseBySliders(page, nJoints, joints) {
  const theta = new Array(3 * nJoints).fill(0);
  for (const [j, v] of Object.entries(joints)) {
    await page.selectOption('#joint', String(j)); // dispatches change
    const applied = await page.evaluate((v) => ['rx', 'ry', 'rz'].map((id, i) => {
      const el = document.getElementById(id);
      el.value = String(v[i]);
      el.dispatchEvent(new Event('input', { bubbles: true }));
      return parseFloat(el.value); // as the browser sanitised it (step 0.01)
    }), v);
    theta.splice(3 * Number(j), 3, ...applied);
  }
  return theta;
}

export async function positions(page) {
  return Float64Array.from(await page.evaluate(() => window.__bodyport.positions()));
}

// ---- PNG -----------------------------------------------------------------------------------
/** Decodes an 8-bit RGB/RGBA non-interlaced PNG (what Chromium writes) to {width, height, rgba}. */
export function decodePng(buf) {
  assert.equal(buf.subarray(1, 4).toString('latin1'), 'PNG');
  let pos = 8, width = 0, height = 0, ctype = 0;
  const idat = [];
  while (pos < buf.length) {
    const len = buf.readUInt32BE(pos);
    const type = buf.subarray(pos + 4, pos + 8).toString('latin1');
    const data = buf.subarray(pos + 8, pos + 8 + len);
    if (type === 'IHDR') {
      width = data.readUInt32BE(0);
      height = data.readUInt32BE(4);
      assert.equal(data[8], 8, 'PNG bit depth');
      ctype = data[9];
      assert.equal(data[12], 0, 'interlaced PNG');
    } else if (type === 'IDAT') idat.push(data);
    pos += 12 + len;
  }
  const bpp = ctype === 6 ? 4 : ctype === 2 ? 3 : 0;
  assert.ok(bpp, `PNG colour type ${ctype}`);
  const raw = zlib.inflateSync(Buffer.concat(idat));
  const stride = width * bpp;
  const px = Buffer.alloc(height * stride);
  for (let y = 0; y < height; y++) {
    const f = raw[y * (stride + 1)];
    const line = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    for (let x = 0; x < stride; x++) {
      const a = x >= bpp ? px[y * stride + x - bpp] : 0;
      const b = y > 0 ? px[(y - 1) * stride + x] : 0;
      const c = x >= bpp && y > 0 ? px[(y - 1) * stride + x - bpp] : 0;
      let v = line[x];
      if (f === 1) v += a;
      else if (f === 2) v += b;
      else if (f === 3) v += (a + b) >> 1;
      else if (f === 4) {
        const p = a + b - c, pa = Math.abs(p - a), pb = Math.abs(p - b), pc = Math.abs(p - c);
        v += pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
      }
      px[y * stride + x] = v & 255;
    }
  }
  const rgba = Buffer.alloc(width * height * 4);
  for (let i = 0; i < width * height; i++) {
    rgba[4 * i] = px[bpp * i];
    rgba[4 * i + 1] = px[bpp * i + 1];
    rgba[4 * i + 2] = px[bpp * i + 2];
    rgba[4 * i + 3] = bpp === 4 ? px[bpp * i + 3] : 255;
  }
  return { width, height, rgba };
}
