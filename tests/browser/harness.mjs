// What every browser test of this folder shares: the command line (--server BIN --web DIR
// --shared DIR --artifacts DIR [--fallback-sequence DIR]), the checks' "ok"/"FAIL" lines and
// their count, the preconditions (Debian's Chromium, playwright-core from web/node_modules, the
// KITTI scans or else the simulated drive: "skipped: ..." and exit 0 when one is absent), the
// KITTI poses, a real terragrid-server on a free loopback port in a data folder of its own,
// Chromium launched headless, and a page's console errors and off-server requests collected.
// Each test keeps only what it checks.
import { spawn } from 'node:child_process';
import { createRequire } from 'node:module';
import fs from 'node:fs';
import path from 'node:path';
import os from 'node:os';

export const CHROMIUM = '/usr/bin/chromium';
// Waits are for a loaded 2-core machine (ctest -j2 beside the other suites), not for speed.
export const patient = (ms) => 3 * ms;
export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// --NAME VALUE pairs; the names in `switches` take no value.
export function parseArgs(argv, switches = []) {
  const out = {};
  for (let i = 0; i < argv.length; ++i) {
    const a = argv[i];
    if (!a.startsWith('--')) throw new Error(`unexpected argument ${a}`);
    const key = a.slice(2);
    if (switches.includes(key)) out[key] = true;
    else out[key] = argv[++i];
  }
  return out;
}

export function skip(reason) {
  console.log(`skipped: ${reason}`);
  process.exit(0);
}

// ---------------------------------------------------------------------------------- results
const t0 = Date.now();
export const elapsed = () => `${((Date.now() - t0) / 1000).toFixed(1)} s`;
export const results = { passed: 0, failed: 0 };
export function check(name, ok, detail = '') {
  if (ok) results.passed += 1;
  else results.failed += 1;
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${name}${detail ? ` (${detail})` : ''} [${elapsed()}]`);
  return ok;
}
// The last line, and the exit status: 0 only when something passed and nothing failed.
export function finish() {
  console.log(`${results.passed} passed, ${results.failed} failed`);
  process.exit(results.failed === 0 && results.passed > 0 ? 0 : 1);
}

// ------------------------------------------------------------------------------ preconditions
// Checks the command line and what the test needs; skips (exit 0) without Chromium,
// playwright-core, one of `webFiles` (paths under web/) or any scans. Returns the scans' folder
// (the KITTI sequence 00 under --shared, else --fallback-sequence), the absolute web folder and
// playwright's chromium.
export function prepare(script, args, webFiles = []) {
  for (const k of ['server', 'web', 'shared', 'artifacts']) {
    if (!args[k]) {
      console.error(`usage: ${script} --server BIN --web DIR --shared DIR --artifacts DIR (missing --${k})`);
      process.exit(2);
    }
  }
  const hasScans = (dir) => dir && fs.existsSync(path.join(dir, 'velodyne', '000000.bin'));
  let sequence = path.join(args.shared, 'data', 'semantickitti', 'sequences', '00');
  if (!fs.existsSync(CHROMIUM)) skip(`${CHROMIUM} not installed`);
  if (!hasScans(sequence)) {
    if (!hasScans(args['fallback-sequence'])) skip(`no KITTI scans under ${sequence} and no --fallback-sequence`);
    console.log(`no KITTI scans under ${sequence}: running on the simulated drive ${args['fallback-sequence']}`);
    sequence = args['fallback-sequence'];
  }
  console.log(`scans from ${sequence}`);
  if (!fs.existsSync(args.server)) {
    console.error(`terragrid-server not found at ${args.server}`);
    process.exit(1);
  }
  const web = path.resolve(args.web);
  for (const f of webFiles) {
    if (!fs.existsSync(path.join(web, f))) skip(`${f} not installed in ${web} (run npm ci in web/)`);
  }
  let chromium;
  try {
    ({ chromium } = createRequire(path.join(web, 'package.json'))('playwright-core'));
  } catch (err) {
    skip(`playwright-core not installed in ${web}/node_modules (run npm ci in web/): ${err.message}`);
  }
  fs.mkdirSync(args.artifacts, { recursive: true });
  return { sequence, web, chromium };
}

// ------------------------------------------------------------------------------- KITTI poses
function readMatrices(file, prefix) {
  return fs
    .readFileSync(file, 'utf8')
    .split('\n')
    .filter((l) => l.trim() && (!prefix || l.startsWith(prefix)))
    .map((l) => l.replace(prefix || '', '').trim().split(/\s+/).map(Number))
    .map((v) => {
      if (v.length !== 12 || !v.every(Number.isFinite)) throw new Error(`bad 3x4 matrix in ${file}`);
      return [...v, 0, 0, 0, 1];
    });
}
const mul = (a, b) => {
  const c = new Array(16).fill(0);
  for (let r = 0; r < 4; ++r) for (let k = 0; k < 4; ++k) for (let col = 0; col < 4; ++col) c[4 * r + col] += a[4 * r + k] * b[4 * k + col];
  return c;
};
// Inverse of a rigid 4x4 transform [R t; 0 1]: [Rᵀ −Rᵀt; 0 1].
const invRigid = (m) => {
  const r = [m[0], m[4], m[8], m[1], m[5], m[9], m[2], m[6], m[10]];
  const t = [m[3], m[7], m[11]];
  const ti = [0, 1, 2].map((i) => -(r[3 * i] * t[0] + r[3 * i + 1] * t[1] + r[3 * i + 2] * t[2]));
  return [r[0], r[1], r[2], ti[0], r[3], r[4], r[5], ti[1], r[6], r[7], r[8], ti[2], 0, 0, 0, 1];
};
// veloPose(i): scan i's sensor pose T = inv(Tr)·P_i·Tr, row-major 4x4 (what kitti_replay sends).
export function kittiPoses(sequence) {
  const Tr = readMatrices(path.join(sequence, 'calib.txt'), 'Tr:')[0];
  const poses = readMatrices(path.join(sequence, 'poses.txt'));
  return (i) => mul(mul(invRigid(Tr), poses[i]), Tr);
}

// ------------------------------------------------------------------------------------ server
// terragrid-server --port 0 --set server.web_dir=WEB --set server.data_dir=TMP --set SETS...;
// start() resolves to its URL once it prints it (60 s at most). Its stderr is passed through
// with a [server] prefix (echo: true) or its last 4 kB kept for the start-up error.
export class Server {
  constructor(binary, web, sets = [], { echo = false } = {}) {
    this.binary = binary;
    this.dataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'terragrid-browser-'));
    // The store is on by default; a test that does not ask for one says so.
    const store = sets.some((kv) => kv.includes('store.enabled')) ? [] : ['store.enabled=false'];
    this.argv = ['--port', '0', ...[`server.web_dir=${web}`, `server.data_dir=${this.dataDir}`, ...sets, ...store].flatMap((kv) => ['--set', kv])];
    this.echo = echo;
    this.base = null;
    this.proc = null;
  }

  start() {
    return new Promise((resolve, reject) => {
      this.proc = spawn(this.binary, this.argv, { stdio: ['ignore', 'pipe', 'pipe'] });
      let out = '';
      let errors = '';
      const timer = setTimeout(() => reject(new Error(`server printed no URL in 60 s; stdout: ${out}`)), 60000);
      this.proc.stdout.on('data', (d) => {
        out += d;
        const m = out.match(/http:\/\/127\.0\.0\.1:(\d+)/);
        if (m && !this.base) {
          clearTimeout(timer);
          this.base = `http://127.0.0.1:${m[1]}`;
          resolve(this.base);
        }
      });
      this.proc.stderr.on('data', (d) => {
        if (this.echo) process.stderr.write(`[server] ${d}`);
        else errors = (errors + d).slice(-4000);
      });
      this.proc.on('exit', (code, signal) => {
        clearTimeout(timer);
        if (!this.base) reject(new Error(`server exited (${code ?? signal}) before listening: ${errors || out}`));
      });
    });
  }

  stop() {
    if (this.proc && this.proc.exitCode === null) this.proc.kill('SIGTERM');
    fs.rmSync(this.dataDir, { recursive: true, force: true });
  }

  api(route, init) {
    return fetch(`${this.base}/api/v1/${route}`, init);
  }

  async apiJson(route) {
    const r = await this.api(route);
    if (!r.ok) throw new Error(`GET ${route}: ${r.status} ${await r.text()}`);
    return r.json();
  }

  // Scan i of `sequence` at pose(i) (moved `dx` metres in x), for `vehicle` (POST
  // /scans?vehicle=) or the default one; the JSON answer.
  async postScan(sequence, pose, i, { vehicle = null, dx = 0 } = {}) {
    const name = String(i).padStart(6, '0');
    const body = fs.readFileSync(path.join(sequence, 'velodyne', `${name}.bin`));
    const m = pose(i);
    m[3] += dx; // row-major: x translation
    const query = m.map((v) => v.toPrecision(12)).join(',');
    const who = vehicle ? `&vehicle=${encodeURIComponent(vehicle)}` : '';
    const r = await this.api(`scans?fields=xyzi&pose=${query}${who}`, {
      method: 'POST',
      body,
      headers: { 'Content-Type': 'application/octet-stream' },
    });
    const text = await r.text();
    if (!r.ok) throw new Error(`POST scan ${name}: ${r.status} ${text}`);
    return JSON.parse(text);
  }

  // /status once `scans` are segmented (and, with octree: true, in the octree).
  async waitSettled(scans, { octree = true, timeoutMs = patient(80000) } = {}) {
    const until = Date.now() + timeoutMs;
    for (;;) {
      const s = await this.apiJson('status');
      if (s.scans_processed >= scans && s.ingest_queue_depth === 0 && (!octree || (s.octree_queue_depth === 0 && s.octree_lag_scans === 0))) return s;
      if (Date.now() > until) throw new Error(`server not settled after ${timeoutMs / 1000} s: ${JSON.stringify(s)}`);
      await sleep(250);
    }
  }
}

// ----------------------------------------------------------------------------------- browser
// Debian's Chromium, headless, without its background traffic; `extra` flags added (WebGL on
// SwiftShader for MapLibre).
export function launchBrowser(chromium, extra = []) {
  return chromium.launch({
    executablePath: CHROMIUM,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking', '--disable-component-update', '--no-first-run', '--disable-sync', '--disable-quic', ...extra],
  });
}

// An error as a test failure's detail: its stack and, for a failed fetch, the cause (undici's
// "fetch failed" says nothing without it).
export function describeError(err) {
  const cause = err && err.cause ? `; cause: ${err.cause.code || ''} ${err.cause.message || err.cause}` : '';
  return `${(err && err.stack) || String(err)}${cause}`;
}

// A new page whose navigations and actions wait as patiently as the tests' own waits: Playwright's
// 30 s default made page.goto fail while the page's scripts came in at 4.5 s each (a CI clone
// beside another and three builds, load 25-30, the sixteenth session).
export async function openPage(browser, options) {
  const page = await browser.newPage(options);
  page.setDefaultTimeout(patient(30000));
  page.setDefaultNavigationTimeout(patient(30000));
  return page;
}

// A page's console errors and page errors (those `allowed(text, url)` accepts are left out)
// and every request that leaves the server at `base` (data: and blob: URLs stay in the page).
export function watchPage(page, base, allowed = () => false) {
  const seen = { consoleErrors: [], offline: [] };
  page.on('console', (m) => {
    if (m.type() !== 'error') return;
    const where = m.location().url || '';
    if (!allowed(m.text(), where)) seen.consoleErrors.push(`${m.text()} @ ${where}`);
  });
  page.on('pageerror', (e) => seen.consoleErrors.push(`page error: ${e.message}`));
  page.on('request', (r) => {
    if (!r.url().startsWith(base) && !/^(data|blob):/.test(r.url())) seen.offline.push(r.url());
  });
  return seen;
}

// In every document of `page` (before its own scripts): window.__testPixels(image[, width,
// height]) draws an <img>, ImageBitmap or canvas into a 2-D canvas at its own size (or the one
// given) and returns { data, width, height } (RGBA bytes): how the tests read what Chromium
// decoded. Call before page.goto.
export function addPixelReader(page) {
  return page.addInitScript(() => {
    window.__testPixels = (image, width = image.naturalWidth || image.width, height = image.naturalHeight || image.height) => {
      const c = document.createElement('canvas');
      c.width = width;
      c.height = height;
      const ctx = c.getContext('2d');
      ctx.drawImage(image, 0, 0);
      return { data: ctx.getImageData(0, 0, width, height).data, width, height };
    };
  });
}
