// test_web_regions.mjs - the browser page's region colours, in real
// headless Chromium against the real daemon (meshikd --demo).
//
// A session opened with "regions": 12 and posed over HTTP (its tip held
// bent and twisted: a pose one weight vector does not give) is opened in
// the page. After one update from the page (the welcome carries no region
// weights; every solved message does), the "colour the mesh by region
// weights" toggle appears; checked, every vertex is drawn with its region's
// weights as a mix of one hue per example: the colours the page draws are
// recomputed here from GET /v1/sessions/{id} (region_labels,
// region_weights) and must agree to float32 rounding, with more than one
// colour on the mesh. Unchecked, the mesh goes back to one colour. A
// session without regions never shows the toggle.
//
// Skips when /usr/bin/chromium, build/meshikd or playwright-core is
// missing. Bounded: after 60 s the run is ended.
import { spawn } from 'node:child_process';
import { createRequire } from 'node:module';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const ROOT = process.env.MESHIK_ROOT || path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const B = process.env.MESHIK_BUILD || path.join(ROOT, 'build');
const CHROMIUM = '/usr/bin/chromium';
const T = 'web_regions';

let failures = 0;
const check = (n, ok, why) => { if (ok) console.log(`PASS ${T}_${n}`); else { failures++; console.log(`FAIL ${T}_${n}: ${why}`); } };

if (!fs.existsSync(CHROMIUM)) { console.log(`SKIP ${T}: ${CHROMIUM} is missing (apt-get install chromium)`); process.exit(0); }
if (!fs.existsSync(path.join(B, 'meshikd'))) { console.log(`SKIP ${T}: ${B}/meshikd is not built`); process.exit(0); }
let chromium;
try {
  chromium = createRequire(path.join(ROOT, 'client/web/package.json'))('playwright-core').chromium;
} catch (e) {
  console.log(`SKIP ${T}: playwright-core is not installed in client/web/node_modules (make web runs npm ci)`);
  process.exit(0);
}

const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'meshik-webr-'));
let daemon = null, browser = null;
const sleep = ms => new Promise(r => setTimeout(r, ms));
async function cleanup() {
  if (browser) { const b = browser; browser = null; await Promise.race([b.close().catch(() => {}), sleep(5000)]); }
  if (daemon && daemon.exitCode === null) {
    daemon.kill('SIGTERM');
    await Promise.race([new Promise(r => daemon.once('exit', r)), sleep(3000)]);
    if (daemon.exitCode === null) daemon.kill('SIGKILL');
  }
  fs.rmSync(tmp, { recursive: true, force: true });
}
// a hang guard, not a time goal: below run.sh's limit, so the daemon and chromium are cleaned up
const watchdog = setTimeout(async () => { console.log(`FAIL ${T}: hung, stopped after 600 s`); await cleanup(); process.exit(1); }, 600000);
async function until(what, fn, ms = 15000) {
  const t0 = Date.now();
  for (;;) {
    const v = await fn();
    if (v) return v;
    if (Date.now() - t0 > ms) throw new Error(`timed out waiting for ${what}`);
    await sleep(50);
  }
}

// The page's colour of a vertex: its region's weights, negative ones as 0,
// normalised, mixing HSL(i / n, 0.7, 0.5) (THREE.Color.setHSL in its working
// space: the plain HSL to RGB formula).
function hslToLinear(h, s, l) {
  const q = l <= 0.5 ? l * (1 + s) : l + s - l * s, p = 2 * l - q;
  const hue = t => {
    if (t < 0) t += 1;
    if (t > 1) t -= 1;
    if (t < 1 / 6) return p + (q - p) * 6 * t;
    if (t < 1 / 2) return q;
    if (t < 2 / 3) return p + (q - p) * 6 * (2 / 3 - t);
    return p;
  };
  return [hue(h + 1 / 3), hue(h), hue(h - 1 / 3)];
}
function expectedColours(labels, W) {
  const n = W[0].length, hues = [...Array(n).keys()].map(i => hslToLinear(i / n, 0.7, 0.5));
  const out = [];
  for (const l of labels) {
    const w = W[l] || [];
    let sum = 0;
    for (let i = 0; i < n; i++) sum += Math.max(0, w[i] || 0);
    let c = [0.55, 0.58, 0.62];
    if (sum > 0) {
      c = [0, 0, 0];
      for (let i = 0; i < n; i++) for (let k = 0; k < 3; k++) c[k] += Math.max(0, w[i] || 0) / sum * hues[i][k];
    }
    out.push(...c);
  }
  return out;
}

async function main() {
  const portFile = path.join(tmp, 'port');
  const log = fs.openSync(path.join(tmp, 'log'), 'w');
  daemon = spawn(path.join(B, 'meshikd'), ['--demo', '--port', '0', '--port-file', portFile, '--web-root', path.join(B, 'web')],
    { stdio: ['ignore', log, log] });
  const port = await until('meshikd to write its port file', () => {
    if (daemon.exitCode !== null) throw new Error(`meshikd exited with status ${daemon.exitCode}`);
    const s = fs.existsSync(portFile) && fs.readFileSync(portFile, 'utf8').trim();
    return s && Number(s) > 0 ? Number(s) : null;
  });
  const base = `http://127.0.0.1:${port}`;
  const call = async (method, p, body, token) => {
    const r = await fetch(base + p, { method, body: body ? JSON.stringify(body) : undefined,
      headers: { 'Content-Type': 'application/json', ...(token ? { Authorization: 'Bearer ' + token } : {}) } });
    if (!r.ok) throw new Error(`${method} ${p}: ${r.status} ${await r.text()}`);
    return r.json();
  };
  const demo = (await call('GET', '/v1/models')).models.find(m => m.name === 'demo-bar');
  const rest = (await call('GET', `/v1/models/${demo.id}/mesh`)).positions;
  const nv = rest.length / 3;
  // Handles: the first vertex and the last ring's vertices, the tip lifted
  // and turned about the bar's axis; a vertex in the middle held in place.
  const xs = [...Array(nv).keys()].map(v => rest[3 * v]);
  const xmax = Math.max(...xs), xmin = Math.min(...xs);
  const tip = [...Array(nv).keys()].filter(v => xs[v] > xmax - 1e-9 * (xmax - xmin + 1)).slice(0, 3);
  const mid = [...Array(nv).keys()].sort((a, b) => Math.abs(xs[a] - (xmin + xmax) / 2) - Math.abs(xs[b] - (xmin + xmax) / 2))[0];
  const L = xmax - xmin;
  const handles = [{ vertex: 0, position: rest.slice(0, 3) }, { vertex: mid, position: rest.slice(3 * mid, 3 * mid + 3) },
    ...tip.map(v => ({ vertex: v, position: [rest[3 * v] - 0.2 * L, rest[3 * v + 1] + 0.4 * L, -rest[3 * v + 2]] }))];

  const s = await call('POST', '/v1/sessions', { model: demo.id, regions: 12 });
  await call('PUT', `/v1/sessions/${s.id}/handles`, { handles }, s.token);
  const plain = await call('POST', '/v1/sessions', { model: demo.id });
  await call('PUT', `/v1/sessions/${plain.id}/handles`, { handles }, plain.token);

  browser = await chromium.launch({ executablePath: CHROMIUM, headless: true, timeout: 20000,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--no-first-run', '--disable-background-networking'] });
  const errors = [];
  const open = async (id, token) => {
    const ctx = await browser.newContext({ viewport: { width: 1000, height: 700 } });
    const page = await ctx.newPage();
    page.setDefaultTimeout(15000);
    page.on('pageerror', e => errors.push(String(e)));
    await page.goto(`${base}/#${new URLSearchParams({ session: id, token })}`);
    await page.waitForFunction(() => window.meshik && window.meshik.state.connected);
    return page;
  };
  const page = await open(s.id, s.token);
  // one update from the page: its solved message carries the region weights
  const far = [...Array(nv).keys()].sort((a, b) => xs[a] - xs[b])[Math.floor(nv / 4)];
  await page.evaluate(v => meshik.addHandle(v), far);
  await page.waitForFunction(() => !document.getElementById('region-colours-row').hidden);
  check('toggle_shown', true, '');
  await page.check('#region-colours');
  const drawn = await until('the page to draw region colours', () => page.evaluate(() => meshik.vertexColours()));
  const state = await call('GET', `/v1/sessions/${s.id}`, null, s.token);
  const pageW = await page.evaluate(() => meshik.state.regionWeights);
  const want = expectedColours(state.region_labels, pageW);
  let worst = 0;
  for (let i = 0; i < want.length; i++) worst = Math.max(worst, Math.abs(want[i] - drawn[i]));
  const distinct = new Set([...Array(nv).keys()].map(v => drawn.slice(3 * v, 3 * v + 3).map(x => x.toFixed(3)).join())).size;
  check('colours_are_the_region_weights', drawn.length === 3 * nv && worst < 1e-5 && distinct > 1
    && JSON.stringify(pageW) === JSON.stringify(state.region_weights),
    `${drawn.length / 3} colours for ${nv} vertices, off by ${worst}, ${distinct} distinct`);
  await page.uncheck('#region-colours');
  await until('the page to drop region colours', () => page.evaluate(() => meshik.vertexColours() === null));
  check('toggle_off', true, '');
  const page2 = await open(plain.id, plain.token);
  await page2.evaluate(v => meshik.addHandle(v), far);
  await sleep(300);
  check('no_toggle_without_regions', await page2.evaluate(() => document.getElementById('region-colours-row').hidden),
    'the toggle is shown for a session without regions');
  check('no_page_errors', errors.length === 0, errors.join('; '));
}

main().catch(e => { failures++; console.log(`FAIL ${T}: ${e && e.stack || e}`); })
  .finally(async () => { clearTimeout(watchdog); await cleanup(); process.exit(failures ? 1 : 0); });
