// bench_web.mjs BUILD_DIR [MODEL] - the browser page's figures (issue 5):
// page load to the first drawn pose of a shared session and of the landing
// (the bare URL, issue 13: goal under 2 s), in headless
// Chromium (software WebGL), and a drag streamed through the page: poses
// drawn per second and round-trip latency percentiles as the page saw them.
//
// Starts meshikd on an ephemeral loopback port, uploads MESHIK_DATA/MODEL
// (reference + its first 4 poses, as in the paper's horse row), pins two
// handles, then opens the session's share link in a fresh browser context
// LOADS times (median, min) and drags one handle around a circle through
// the page's own drag path. Needs ../shared/data and /usr/bin/chromium;
// says which is missing and exits 0 without them.
import { spawn } from 'node:child_process';
import { createRequire } from 'node:module';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const B = path.resolve(process.argv[2] || path.join(ROOT, 'build'));
const MODEL = process.argv[3] || 'horse';
const DATA = process.env.MESHIK_DATA || path.join(ROOT, '../shared/data');
const D = path.join(DATA, MODEL);
const LOADS = 5, DRAG_FRAMES = Number(process.env.DRAG_FRAMES || 120);
const say = s => console.log('web bench: ' + s);

if (!fs.existsSync(path.join(D, 'reference.obj'))) { say(`${D}/reference.obj not found (MESHIK_DATA), skipped`); process.exit(0); }
if (!fs.existsSync('/usr/bin/chromium')) { say('/usr/bin/chromium is missing, skipped'); process.exit(0); }
if (!fs.existsSync(path.join(B, 'web', 'index.html'))) { say(`${B}/web is not built (make web), skipped`); process.exit(0); }
const { chromium } = createRequire(path.join(ROOT, 'client/web/package.json'))('playwright-core');

const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'meshik-web-bench-'));
const portFile = path.join(tmp, 'port');
const daemon = spawn(path.join(B, 'meshikd'), ['--port', '0', '--port-file', portFile, '--quiet', '--web-root', path.join(B, 'web')],
  { stdio: ['ignore', 'ignore', 'inherit'] });
let browser = null;
const sleep = ms => new Promise(r => setTimeout(r, ms));
const median = a => { const s = [...a].sort((x, y) => x - y); return s.length ? s[Math.floor((s.length - 1) / 2)] : NaN; };
const pct = (a, p) => { const s = [...a].sort((x, y) => x - y); return s.length ? s[Math.min(s.length - 1, Math.floor(p / 100 * s.length))] : NaN; };

async function main() {
  for (let i = 0; i < 100 && !(fs.existsSync(portFile) && fs.readFileSync(portFile, 'utf8').trim()); i++) await sleep(100);
  const base = `http://127.0.0.1:${fs.readFileSync(portFile, 'utf8').trim()}`;
  const api = async (p, opts = {}) => {
    const r = await fetch(base + p, opts);
    if (!r.ok) throw new Error(`${p}: ${r.status} ${await r.text()}`);
    return r.json();
  };
  const fd = new FormData();
  fd.append('name', MODEL);
  fd.append('reference', new Blob([fs.readFileSync(path.join(D, 'reference.obj'))]), 'reference.obj');
  const poses = fs.readdirSync(path.join(D, 'poses')).filter(f => f.endsWith('.obj')).sort().slice(0, 4);
  for (const f of poses) fd.append('example', new Blob([fs.readFileSync(path.join(D, 'poses', f))]), f);
  const t0 = Date.now();
  const model = await api('/v1/models', { method: 'POST', body: fd });
  say(`${MODEL} (${model.vertices} vertices, ${model.examples} examples) uploaded in ${((Date.now() - t0) / 1000).toFixed(2)} s`);
  const mesh = await api(`/v1/models/${model.id}/mesh`);
  const P = mesh.positions, vtx = v => [P[3 * v], P[3 * v + 1], P[3 * v + 2]];
  const dist = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);
  let far = 0;
  for (let v = 0; v < model.vertices; v++) if (dist(vtx(v), vtx(0)) > dist(vtx(far), vtx(0))) far = v;
  const diag = dist(model.bounds.min, model.bounds.max);
  const sess = await api('/v1/sessions', { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify({ model: model.id, mode: 'nonlinear' }) });
  await api(`/v1/sessions/${sess.id}/handles`, {
    method: 'PUT', headers: { 'Content-Type': 'application/json', Authorization: 'Bearer ' + sess.token },
    body: JSON.stringify({ seq: 1, handles: [{ vertex: 0, position: vtx(0) }, { vertex: far, position: vtx(far) }] }),
  });
  const link = `${base}/#session=${sess.id}&token=${sess.token}&name=bench`;

  browser = await chromium.launch({
    executablePath: '/usr/bin/chromium', headless: true,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync', '--disable-quic'],
  });
  const loads = [], marks = [];
  let page = null;
  for (let i = 0; i < LOADS; i++) {
    if (page) await page.context().close();
    page = await (await browser.newContext({ viewport: { width: 1280, height: 800 } })).newPage();
    await page.goto(link);
    await page.waitForFunction(() => window.meshik && meshik.state.firstMeshMs !== null, null, { timeout: 60000 });
    loads.push(await page.evaluate(() => meshik.state.firstMeshMs));
    marks.push(await page.evaluate(() => meshik.state.timings));
  }
  say(`page load to first drawn pose (${model.vertices} vertices, ${LOADS} fresh loads): median ${median(loads).toFixed(0)} ms, min ${Math.min(...loads).toFixed(0)} ms`);
  const mk = k => median(marks.map(m => m[k])).toFixed(0);
  say(`  of which (medians, ms since navigation): modules run ${mk('script')}, session opened ${mk('open')}, ` +
    `reference mesh in ${mk('mesh')}, welcome pose in ${mk('welcome')}`);
  // The landing (issue 13): the bare URL, which opens a session on the only
  // model by itself; goal: the mesh drawn within 2 s of navigation start.
  const lands = [];
  for (let i = 0; i < LOADS; i++) {
    const lp = await (await browser.newContext({ viewport: { width: 1280, height: 800 } })).newPage();
    await lp.goto(base + '/');
    await lp.waitForFunction(() => window.meshik && meshik.state.firstMeshMs !== null, null, { timeout: 60000 });
    lands.push(await lp.evaluate(() => meshik.state.firstMeshMs));
    await lp.context().close();
  }
  say(`landing (bare URL, session opened by the page; ${LOADS} fresh loads): page load to first drawn mesh median ` +
    `${median(lands).toFixed(0)} ms, min ${Math.min(...lands).toFixed(0)} ms (goal: under 2000 ms)`);

  if (process.env.EDGES === '0') await page.uncheck('#wireframe');
  if (process.env.EDGES === '1') await page.check('#wireframe');
  const edges = await page.evaluate(() => document.querySelector('#wireframe').checked);
  // A drag around a circle of radius 10% of the diagonal, one point per
  // animation frame, streamed as the gizmo streams it (no waiting).
  const r = await page.evaluate(async ([v, c, rad, n]) => {
    const path = [];
    for (let i = 1; i <= n; i++) {
      const a = 2 * Math.PI * i / n;
      path.push([c[0] + rad * Math.sin(a), c[1] + rad * (1 - Math.cos(a)), c[2]]);
    }
    const solves = [];
    const t0 = performance.now(), pose0 = meshik.state.pose, r0 = meshik.rttSamples().length;
    let last = pose0;
    const work = [];
    const watch = setInterval(() => {
      if (meshik.state.pose !== last) { last = meshik.state.pose; solves.push(meshik.state.solveMs); work.push(meshik.state.poseWorkMs); }
    }, 5);
    await meshik.dragPath(v, path);
    clearInterval(watch);
    const fps = meshik.state.fps;
    return { fps, ms: performance.now() - t0, poses: meshik.state.pose - pose0, rtts: meshik.rttSamples().slice(r0), solves, work };
  }, [far, vtx(far), 0.1 * diag, DRAG_FRAMES]);
  say(`drag through the page (${DRAG_FRAMES} frames, streamed): ${(r.poses / (r.ms / 1000)).toFixed(1)} poses/s, ` +
    `round trip p50 ${pct(r.rtts, 50).toFixed(1)} ms, p99 ${pct(r.rtts, 99).toFixed(1)} ms; server solve p50 ${pct(r.solves, 50).toFixed(1)} ms, page work per pose p50 ${pct(r.work, 50).toFixed(1)} ms; ` +
    `page frame rate ${r.fps.toFixed(0)} fps (software WebGL, edges ${edges ? 'on' : 'off'}), drag took ${(r.ms / 1000).toFixed(1)} s`);
}

const watchdog = setTimeout(() => { say('timed out after 600 s'); daemon.kill('SIGKILL'); process.exit(1); }, 600000);
let rc = 0;
try { await main(); } catch (e) { say('failed: ' + (e && e.message ? e.message.split('\n')[0] : e)); rc = 1; }
clearTimeout(watchdog);
if (browser) await browser.close().catch(() => {});
daemon.kill('SIGTERM');
fs.rmSync(tmp, { recursive: true, force: true });
process.exit(rc);
