// test_web_review.mjs - the page's review tools (issue 12) in real headless
// Chromium against a real meshikd (--demo), driven with playwright-core.
//
// What it asserts, each from the page's own state compared with what the
// test fetches from the daemon itself:
//   - timeline: moving the scrubber to pose 2 shows GET .../poses/2's float32
//     positions exactly, and the session does not move (GET: same pose);
//     a pose another editor makes meanwhile is held, and "live" shows it
//     (= GET .../mesh); "restore" (editor) makes a new pose whose handles
//     are pose 2's; a viewer's page offers no restore and the server
//     refuses one (403);
//   - notes: a viewer adds a note through the form on the selected handle's
//     vertex; the editor's page gets it over the WebSocket, lists it and
//     pins it on the mesh; a click on it in the list shows its pose;
//   - mirror: with the toggle on, a drag of a handle off the symmetry plane
//     also sets the server's mirror vertex (GET /v1/models/{id}/mirror) at
//     the reflected target (1e-12 x diagonal) and the pose holds both;
//   - export: the "Animation (.glb)" button downloads a glTF file, and
//     three.js's GLTFLoader, in the page, loads the session's export.glb
//     and plays its animation (AnimationMixer): at each frame the morphed
//     positions (base + influences x targets, float32) equal the pose's
//     float32 positions (GET .../poses/{n}) within one float32 ulp of the
//     coordinates (see gltf.c);
//   - with ../shared/data/horse (skipped, saying so, when absent): the same
//     GLTFLoader check on a 200-pose horse history, and a mirrored drag on
//     the horse through the page's toggle: the mirror handle is at the
//     reflected target and the pose holds the pair to 1e-9 x diagonal.
// Skips when /usr/bin/chromium, build/meshikd or playwright-core is missing.
// Screenshot: tests/artifacts/web-review.png. Bounded: 150 s.
import { spawn } from 'node:child_process';
import { createRequire } from 'node:module';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const ROOT = process.env.MESHIK_ROOT || path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const B = process.env.MESHIK_BUILD || path.join(ROOT, 'build');
const DATA = process.env.MESHIK_DATA || path.join(ROOT, '..', 'shared', 'data');
const CHROMIUM = '/usr/bin/chromium';
const ART = path.join(ROOT, 'tests', 'artifacts');
const T = 'web_review';

let failures = 0;
const pass = n => console.log(`PASS ${T}_${n}`);
const fail = (n, why) => { failures++; console.log(`FAIL ${T}_${n}: ${why}`); };
const check = (n, ok, why) => (ok ? pass(n) : fail(n, why));

if (!fs.existsSync(CHROMIUM)) { console.log(`SKIP ${T}: ${CHROMIUM} is missing (apt-get install chromium)`); process.exit(0); }
if (!fs.existsSync(path.join(B, 'meshikd'))) { console.log(`SKIP ${T}: ${B}/meshikd is not built`); process.exit(0); }
let chromium;
try {
  chromium = createRequire(path.join(ROOT, 'client/web/package.json'))('playwright-core').chromium;
} catch (e) {
  console.log(`SKIP ${T}: playwright-core is not installed in client/web/node_modules (make web runs npm ci)`);
  process.exit(0);
}
if (!fs.existsSync(path.join(B, 'web', 'review.js'))) {
  console.log(`FAIL ${T}: ${B}/web/review.js is missing (make web)`);
  process.exit(1);
}

fs.mkdirSync(ART, { recursive: true });
const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'meshik-webrev-'));
let daemon = null, browser = null;

async function cleanup() {
  if (browser) { const b = browser; browser = null; await Promise.race([b.close().catch(() => {}), sleep(5000)]); }
  if (daemon && daemon.exitCode === null) {
    daemon.kill('SIGTERM');
    await Promise.race([new Promise(r => daemon.once('exit', r)), sleep(3000)]);
    if (daemon.exitCode === null) daemon.kill('SIGKILL');
  }
  fs.rmSync(tmp, { recursive: true, force: true });
}
const watchdog = setTimeout(async () => {
  console.log(`FAIL ${T}: timed out after 150 s`);
  await cleanup();
  process.exit(1);
}, 150000);

function sleep(ms) { return new Promise(r => setTimeout(r, ms)); }
async function until(what, fn, ms = 10000) {
  const t0 = Date.now();
  for (;;) {
    const v = await fn();
    if (v) return v;
    if (Date.now() - t0 > ms) throw new Error(`timed out waiting for ${what}`);
    await sleep(50);
  }
}
const vec = (p, v) => [p[3 * v], p[3 * v + 1], p[3 * v + 2]];
const dist = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);

// In the page: loads export.glb with GLTFLoader, plays its animation with an
// AnimationMixer and, at the middle of each frame, applies the morph
// influences on the CPU (float32); returns, per frame, the largest
// difference to that pose's float32 positions beyond one ulp of the larger
// of the base and pose coordinates (0 = within), and the frame count.
async function gltfFrames(page, sessionId, token, from, to) {
  return page.evaluate(async ([sid, tok, from, to]) => {
    const THREE = await import('three');
    const { GLTFLoader } = await import('three/addons/loaders/GLTFLoader.js');
    const res = await fetch(`/v1/sessions/${sid}/export.glb?from=${from}&to=${to}&fps=30`, { headers: { Authorization: 'Bearer ' + tok } });
    if (!res.ok) return { error: res.status + ' ' + await res.text() };
    const buf = await res.arrayBuffer();
    const gltf = await new GLTFLoader().parseAsync(buf, '');
    let mesh = null;
    gltf.scene.traverse(o => { if (o.isMesh && !mesh) mesh = o; });
    const clip = gltf.animations[0];
    const mixer = new THREE.AnimationMixer(gltf.scene);
    const action = mixer.clipAction(clip);
    action.setLoop(THREE.LoopOnce, 1);
    action.clampWhenFinished = true;  // the last frame holds past the clip's end
    action.play();
    const base = mesh.geometry.getAttribute('position').array;
    const targets = mesh.geometry.morphAttributes.position.map(a => a.array);
    const rel = mesh.geometry.morphTargetsRelative;
    const out = [];
    for (let k = 0; k <= to - from; k++) {
      mixer.setTime((k + 0.5) / 30);
      const w = mesh.morphTargetInfluences;
      const r = await fetch(`/v1/sessions/${sid}/poses/${from + k}`, { headers: { Accept: 'application/octet-stream', Authorization: 'Bearer ' + tok } });
      const want = new Float32Array(await r.arrayBuffer());
      let worst = 0;
      for (let i = 0; i < base.length; i++) {
        let x = base[i];
        for (let t = 0; t < targets.length; t++) if (w[t] !== 0) x = Math.fround(x + w[t] * (rel ? targets[t][i] : targets[t][i] - base[i]));
        const over = Math.abs(x - want[i]) - 2 ** -23 * Math.max(Math.abs(base[i]), Math.abs(want[i]));
        if (over > worst) worst = over;
      }
      out.push(worst);
    }
    return { frames: targets.length, duration: clip.duration, tracks: clip.tracks.length, worst: out,
      interpolation: clip.tracks[0] && clip.tracks[0].getInterpolation() };
  }, [sessionId, token, from, to]);
}

async function main() {
  const portFile = path.join(tmp, 'port');
  const log = fs.openSync(path.join(ART, 'web-review-meshikd.log'), 'w');
  daemon = spawn(path.join(B, 'meshikd'), ['--demo', '--port', '0', '--port-file', portFile, '--web-root', path.join(B, 'web')],
    { stdio: ['ignore', log, log] });
  const port = await until('meshikd to write its port file', () => {
    if (daemon.exitCode !== null) throw new Error(`meshikd exited with status ${daemon.exitCode}`);
    const s = fs.existsSync(portFile) && fs.readFileSync(portFile, 'utf8').trim();
    return s && Number(s) > 0 ? Number(s) : null;
  });
  const base = `http://127.0.0.1:${port}`;
  const req = async (method, p, token, body, accept) => {
    const h = {};
    if (token) h.Authorization = 'Bearer ' + token;
    if (body !== undefined) h['Content-Type'] = 'application/json';
    if (accept) h.Accept = accept;
    return fetch(base + p, { method, headers: h, body: body === undefined ? undefined : JSON.stringify(body) });
  };
  const get = async (p, token) => {
    const r = await req('GET', p, token);
    if (!r.ok) throw new Error(`GET ${p}: ${r.status} ${await r.text()}`);
    return r.json();
  };
  const getF32 = async (p, token) => new Float32Array(await (await req('GET', p, token, undefined, 'application/octet-stream')).arrayBuffer());
  const demo = (await get('/v1/models')).models.find(m => m.name === 'demo-bar');
  const rest = (await get(`/v1/models/${demo.id}/mesh`)).positions;
  const lo = [0, 1, 2].map(k => Math.min(...rest.filter((_, i) => i % 3 === k)));
  const hi = [0, 1, 2].map(k => Math.max(...rest.filter((_, i) => i % 3 === k)));
  const diag = dist(lo, hi);
  const f32tol = (Math.max(...rest.map(Math.abs)) + diag) * 8 * 2 ** -24;

  browser = await chromium.launch({
    executablePath: CHROMIUM, headless: true, timeout: 20000,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync', '--disable-quic'],
  });
  const pageErrors = [];
  const open = async (url) => {
    const ctx = await browser.newContext({ viewport: { width: 1280, height: 800 }, acceptDownloads: true });
    const page = await ctx.newPage();
    page.setDefaultTimeout(15000);
    page.on('pageerror', e => pageErrors.push(String(e)));
    await page.goto(url);
    await page.waitForFunction(() => window.meshik && window.meshik.ready);
    return page;
  };

  // --- a session with a few poses
  const a = await open(base + '/#name=alice');
  await a.selectOption('#model-select', demo.id);
  await a.click('#btn-open');
  await a.waitForFunction(() => meshik.state.connected);
  const { sessionId, token, tokens } = await a.evaluate(() => ({ sessionId: meshik.state.sessionId, token: meshik.state.token,
    tokens: meshik.state.tokens }));
  const nv = rest.length / 3;
  const vA = 0, vB = nv - 1;       // the two cap centres (on the plane z = 0)
  await a.evaluate(v => meshik.addHandle(v), vA);
  await a.evaluate(v => meshik.addHandle(v), vB);
  const tip = vec(rest, vB);
  for (let k = 1; k <= 3; k++) await a.evaluate(([v, g]) => meshik.dragHandle(v, g, 2), [vB, [tip[0], tip[1] + 0.2 * k, tip[2]]]);
  const s1 = await get(`/v1/sessions/${sessionId}`, token);
  const h2 = (await get(`/v1/sessions/${sessionId}/history?from=2&limit=1`, token)).poses[0];

  // --- timeline: a past pose, the session untouched
  const past = await getF32(`/v1/sessions/${sessionId}/poses/2`, token);
  await a.evaluate(() => { const s = document.querySelector('#scrubber'); s.value = '2'; s.dispatchEvent(new Event('input')); });
  await a.waitForFunction(() => meshik.review.info().shown === 2);
  const shown = await a.evaluate(() => meshik.positions());
  const same = shown.length === past.length && shown.every((x, i) => x === past[i]);
  const s1b = await get(`/v1/sessions/${sessionId}`, token);
  check('scrub_shows_past_pose', same && s1b.pose === s1.pose && (await a.textContent('#timeline-pose')).includes('pose 2'),
    `page equals pose 2: ${same}, session pose ${s1.pose} -> ${s1b.pose}`);

  // another editor's pose meanwhile is held; "live" shows it
  const b = await open(`${base}/#${new URLSearchParams({ session: sessionId, token: tokens.editor, name: 'bob' })}`);
  await b.waitForFunction(() => meshik.state.connected);
  await b.evaluate(([v, g]) => meshik.dragHandle(v, g, 2), [vB, [tip[0] + 0.1, tip[1] + 0.9, tip[2]]]);
  const poseB = await b.evaluate(() => meshik.state.pose);
  await a.waitForFunction(p => meshik.state.pose >= p, poseB);
  const stillPast = await a.evaluate(() => meshik.positions());
  await a.click('#btn-live');
  await a.waitForFunction(() => meshik.review.info().shown === null);
  const liveNow = await a.evaluate(() => meshik.positions());
  const srvNow = await getF32(`/v1/sessions/${sessionId}/mesh`, token);
  check('live_after_scrub', stillPast.every((x, i) => x === past[i]) && liveNow.every((x, i) => x === srvNow[i]),
    'while scrubbed the page kept pose 2; live shows GET mesh');

  // restore pose 2 (editor): a new pose with pose 2's handles
  await a.evaluate(() => meshik.review.showPose(2));
  const poseBefore = (await get(`/v1/sessions/${sessionId}`, token)).pose;
  await a.click('#btn-restore');
  await a.waitForFunction(p => meshik.state.pose > p && meshik.review.info().shown === null, poseBefore);
  const s2 = await get(`/v1/sessions/${sessionId}`, token);
  const h2full = await get(`/v1/sessions/${sessionId}/history?from=2&limit=1`, token);
  const tip2 = h2full.poses[0].changed.find(c => c.vertex === vB);
  const sB = s2.handles.find(h => h.vertex === vB);
  check('restore', s2.pose === poseBefore + 1 && sB && tip2 && dist(sB.position, tip2.position) === 0 && s2.handles.length === 2,
    `pose ${poseBefore} -> ${s2.pose}, handle ${sB && sB.position} vs pose 2's ${tip2 && tip2.position} (${JSON.stringify(h2.changed)})`);

  // --- a viewer: no restore; notes through the form reach the editor
  const w = await open(`${base}/#${new URLSearchParams({ session: sessionId, token: tokens.viewer, name: 'lead' })}`);
  await w.waitForFunction(() => meshik.state.connected && meshik.state.role === 'viewer');
  const wRestore = await w.evaluate(() => document.querySelector('#btn-restore').hidden);
  const forced = await req('POST', `/v1/sessions/${sessionId}/restore`, tokens.viewer, { pose: 2 });
  check('viewer_no_restore', wRestore && forced.status === 403, `button hidden ${wRestore}, forced restore ${forced.status}`);
  await w.click(`#handles li:has(.hv:text-is("v${vB}"))`);
  await w.fill('#note-text', 'tip too high \u2014 check');
  await w.click('#btn-note');
  await w.waitForFunction(() => meshik.review.info().notes.length === 1);
  await a.waitForFunction(() => meshik.review.info().notes.length === 1);
  const aNotes = await a.evaluate(() => ({ info: meshik.review.info(), list: document.querySelector('#notes').textContent }));
  const n0 = aNotes.info.notes[0];
  const srvNotes = await get(`/v1/sessions/${sessionId}/notes`, tokens.viewer);
  check('note_via_websocket', n0.text === 'tip too high \u2014 check' && n0.vertex === vB && n0.author === 'lead' && n0.pose === s2.pose
    && aNotes.info.pins === 1 && aNotes.list.includes('tip too high') && srvNotes.total === 1,
    `editor page ${JSON.stringify(aNotes.info.notes)}, pins ${aNotes.info.pins}, server ${JSON.stringify(srvNotes)}`);
  // a note on an older pose; a click on it jumps there
  await req('POST', `/v1/sessions/${sessionId}/notes`, token, { pose: 1, text: 'first pose', vertex: vA });
  await a.waitForFunction(() => meshik.review.info().notes.length === 2);
  await a.click('#notes li[data-note="2"]');
  await a.waitForFunction(() => meshik.review.info().shown === 1);
  const p1 = await getF32(`/v1/sessions/${sessionId}/poses/1`, token);
  const shown1 = await a.evaluate(() => meshik.positions());
  check('note_click_jumps', shown1.every((x, i) => x === p1[i]), 'clicking the note on pose 1 shows pose 1');
  await a.click('#btn-live');
  await w.context().close();
  await b.context().close();

  // --- mirror: a drag off the plane sets the mirror vertex too
  await a.click('#mirror');
  await a.waitForFunction(() => meshik.review.info().mirror !== null);
  const mm = await get(`/v1/models/${demo.id}/mirror`);
  const vm = [...Array(nv).keys()].find(v => Math.abs(rest[3 * v + 2]) > 0.1 && mm.map[v] >= 0 && mm.map[v] !== v && rest[3 * v] > 1.5 && rest[3 * v] < 2.5);
  const partner = mm.map[vm];
  await a.evaluate(v => meshik.addHandle(v), vm);
  const pv = vec(await a.evaluate(() => meshik.positions()), vm);
  const goal = [pv[0], pv[1] + 0.15, pv[2] + 0.1];
  await a.evaluate(([v, g]) => meshik.dragHandle(v, g, 4), [vm, goal]);
  const s3 = await get(`/v1/sessions/${sessionId}`, token);
  const reflect = p => {
    const c = mm.plane.point, n = mm.plane.normal;
    const t = (p[0] - c[0]) * n[0] + (p[1] - c[1]) * n[1] + (p[2] - c[2]) * n[2];
    return p.map((x, k) => x - 2 * t * n[k]);
  };
  const hv = s3.handles.find(h => h.vertex === vm), hp = s3.handles.find(h => h.vertex === partner);
  const pos3 = (await get(`/v1/sessions/${sessionId}/mesh`, token)).positions;
  const eH = hv && hp ? dist(hp.position, reflect(hv.position)) / diag : 1;
  const eP = dist(vec(pos3, partner), reflect(vec(pos3, vm))) / diag;
  check('mirror_drag', hv && dist(hv.position, goal) === 0 && eH <= 1e-12 && eP <= 1e-9,
    `vertex ${vm} (mirror ${partner}): handle ${hv && hv.position}, mirror handle ${hp && hp.position} (${eH} x diag), pose ${eP} x diag`);
  await a.click('#btn-frame');
  await a.waitForTimeout(200);
  await a.screenshot({ path: path.join(ART, 'web-review.png') });

  // --- export: the button downloads a .glb; GLTFLoader plays it
  const [dl] = await Promise.all([a.waitForEvent('download'), a.click('#btn-anim')]);
  const file = path.join(tmp, 'anim.glb');
  await dl.saveAs(file);
  const head = fs.readFileSync(file).subarray(0, 4).toString('latin1');
  const last = (await get(`/v1/sessions/${sessionId}`, token)).pose;
  const g = await gltfFrames(a, sessionId, token, 1, last);
  check('export_button', head === 'glTF' && dl.suggestedFilename().endsWith('.glb'), `downloaded ${dl.suggestedFilename()} starting ${head}`);
  check('gltfloader_plays_export', !g.error && g.frames === last && g.tracks === 1 && g.interpolation === 2300
    && g.worst.every(x => x <= 0) && Math.abs(g.duration - (last - 1) / 30) < 1e-6,
    JSON.stringify(g).slice(0, 300));

  // --- the horse: a 200-pose history through GLTFLoader
  const horse = path.join(DATA, 'horse', 'reference.obj');
  if (!fs.existsSync(horse)) {
    console.log(`SKIP ${T}_horse: no ../shared/data: ${horse} is absent`); // the one skip CI allows (tests/run.sh)
  } else {
    const fd = new FormData();
    fd.append('name', 'horse');
    fd.append('reference', new Blob([fs.readFileSync(horse)]), 'reference.obj');
    for (const p of fs.readdirSync(path.join(DATA, 'horse', 'poses')).sort())
      fd.append('example', new Blob([fs.readFileSync(path.join(DATA, 'horse', 'poses', p))]), p);
    const m = await (await fetch(base + '/v1/models', { method: 'POST', body: fd })).json();
    const hs = await (await req('POST', '/v1/sessions', null, { model: m.id })).json();
    const hpos = (await get(`/v1/models/${m.id}/mesh`)).positions;
    const hn = hpos.length / 3;
    let top = 0, low = 0;
    for (let v = 0; v < hn; v++) { if (hpos[3 * v + 1] > hpos[3 * top + 1]) top = v; if (hpos[3 * v + 1] < hpos[3 * low + 1]) low = v; }
    for (let k = 1; k <= 200; k++) {
      const r = await req('PUT', `/v1/sessions/${hs.id}/handles`, hs.token, { handles: [
        { vertex: low, position: vec(hpos, low) },
        { vertex: top, position: [hpos[3 * top] + 0.001 * k, hpos[3 * top + 1] - 0.0007 * k, hpos[3 * top + 2]] }] });
      if (!r.ok) throw new Error('horse PUT ' + r.status);
      await r.arrayBuffer();
    }
    const gh = await gltfFrames(a, hs.id, hs.token, 1, 200);
    check('horse_gltfloader', !gh.error && gh.frames === 200 && gh.worst.every(x => x <= 0), JSON.stringify(gh).slice(0, 300));
    // the page's mirror toggle on the horse: a drag sets the mirror vertex too
    await a.evaluate(([id, t]) => meshik.openSession(id, t), [hs.id, hs.token]);
    if (!(await a.evaluate(() => meshik.review.info().mirrorOn))) await a.click('#mirror');
    await a.waitForFunction(() => meshik.review.info().mirror !== null);
    const hm = await get(`/v1/models/${m.id}/mirror`);
    const hlo = [0, 1, 2].map(k => Math.min(...hpos.filter((_, i) => i % 3 === k)));
    const hhi = [0, 1, 2].map(k => Math.max(...hpos.filter((_, i) => i % 3 === k)));
    const hdiag = dist(hlo, hhi);
    const side = v => [0, 1, 2].reduce((t, k) => t + (hpos[3 * v + k] - hm.plane.point[k]) * hm.plane.normal[k], 0);
    let hvtx = -1;
    for (let v = 0; v < hn && hvtx < 0; v += 7) if (hm.map[v] >= 0 && hm.map[v] !== v && Math.abs(side(v)) > 0.05 * hdiag && v !== top && v !== low) hvtx = v;
    await a.evaluate(v => meshik.addHandle(v), hvtx);
    const hp0 = vec(await a.evaluate(() => meshik.positions()), hvtx);
    const hgoal = [hp0[0] + 0.02 * hdiag, hp0[1] + 0.03 * hdiag, hp0[2]];
    await a.evaluate(([v, g]) => meshik.dragHandle(v, g, 4), [hvtx, hgoal]);
    const hsrv = await get(`/v1/sessions/${hs.id}`, hs.token);
    const hpose = (await get(`/v1/sessions/${hs.id}/mesh`, hs.token)).positions;
    const hrefl = p => { const t = [0, 1, 2].reduce((x, k) => x + (p[k] - hm.plane.point[k]) * hm.plane.normal[k], 0); return p.map((x, k) => x - 2 * t * hm.plane.normal[k]); };
    const hmate = hm.map[hvtx];
    const hh = hsrv.handles.find(h => h.vertex === hmate);
    const eHold = dist(vec(hpose, hmate), hrefl(vec(hpose, hvtx))) / hdiag;
    check('horse_mirror_drag', hh && dist(hh.position, hrefl(hgoal)) / hdiag <= 1e-12 && dist(vec(hpose, hvtx), hgoal) / hdiag <= 1e-9 && eHold <= 1e-9,
      `vertex ${hvtx} mirror ${hmate}: mirror handle ${hh && hh.position}, pose holds the pair to ${eHold} x diagonal`);
  }
  check('no_page_errors', pageErrors.length === 0, pageErrors.join('; '));
}

try {
  await main();
} catch (e) {
  fail('run', e && e.message ? e.message.split('\n')[0] : String(e));
}
clearTimeout(watchdog);
await cleanup();
process.exit(failures ? 1 : 0);
