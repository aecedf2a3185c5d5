// test_web.mjs - the browser posing page in real headless Chromium against
// a real meshikd (--demo), driven with playwright-core.
//
// What it asserts, each from the page's own state compared with what the
// test fetches from the daemon itself:
//   - the landing: the bare URL opens a session on the only model by itself,
//     draws the mesh with nothing clicked (the time is printed; its 2 s goal
//     is bench_web's), shows a hint naming the first gesture, and a real
//     click on the mesh then a real drag of the gizmo's arrow pose it,
//     nothing else clicked first;
//   - a real mouse click on the canvas pins the vertex under the cursor, and
//     a real mouse drag of the gizmo's y arrow moves that handle along y only;
//   - after a second handle and a drag, the page's positions equal the
//     session's pose (GET /v1/sessions/{id}/mesh) to float32 precision, the
//     dragged vertex is on its target (hard constraint) and the mesh followed;
//   - undo, redo and reset move the handles and the pose with them;
//   - a second browser context opened from the edit link (the editor token the
//     session was created with) sees the same pose, sees the first person in
//     its presence list (and vice versa), and sees a later drag of the first
//     person live, with that person as the owner;
//   - a third context opened from the view link (the viewer token) is
//     watch-only: it shows the "viewing" badge and the replica's name, sees
//     the owner's drag, and a real mouse drag on where the gizmo would be, a
//     click on the mesh and the Delete key change nothing on the server
//     (GET /v1/sessions/{id}: same handles, same pose) and send nothing; an
//     update forced past the page's check gets the server's "forbidden",
//     shown in its words; only the owner's page offers deleting the
//     session, and deleting it there makes the server forget it (404);
//   - a dropped WebSocket reconnects by itself with the whole state;
//   - the OBJ export holds the current pose and the .glb export is glTF;
//   - OBJ and Draco uploads through the form open a session on the new model;
//   - the server's refusals are shown in its own words: a malformed OBJ, a
//     wrong token in a share link, removing the last handle (a WebSocket
//     "error" message).
// Skips when /usr/bin/chromium, build/meshikd or playwright-core is missing
// (and the Draco upload when draco_encoder is). Screenshots go to
// tests/artifacts/web*.png. Bounded: after 90 s the run is ended, daemon and
// browser with it.
import { spawn, spawnSync } from 'node:child_process';
import { createRequire } from 'node:module';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';

const ROOT = process.env.MESHIK_ROOT || path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const B = process.env.MESHIK_BUILD || path.join(ROOT, 'build');
const CHROMIUM = '/usr/bin/chromium';
const ART = path.join(ROOT, 'tests', 'artifacts');
const T = 'web';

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
if (!fs.existsSync(path.join(B, 'web', 'index.html'))) {
  console.log(`FAIL ${T}: ${B}/web/index.html is missing (make web)`);
  process.exit(1);
}

fs.mkdirSync(ART, { recursive: true });
const tmp = fs.mkdtempSync(path.join(os.tmpdir(), 'meshik-web-'));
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
  console.log(`FAIL ${T}: timed out after 90 s`);
  await cleanup();
  process.exit(1);
}, 90000);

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
function maxDiff(a, b) {
  if (a.length !== b.length) return Infinity;
  let m = 0;
  for (let i = 0; i < a.length; i++) m = Math.max(m, Math.abs(a[i] - b[i]));
  return m;
}
const vec = (p, v) => [p[3 * v], p[3 * v + 1], p[3 * v + 2]];
const dist = (a, b) => Math.hypot(a[0] - b[0], a[1] - b[1], a[2] - b[2]);

async function main() {
  // --- daemon
  const portFile = path.join(tmp, 'port');
  const log = fs.openSync(path.join(ART, 'web-meshikd.log'), 'w');
  const REPLICA = 'web-test-replica';
  daemon = spawn(path.join(B, 'meshikd'), ['--demo', '--port', '0', '--port-file', portFile, '--web-root', path.join(B, 'web'),
    '--replica', REPLICA],
    { stdio: ['ignore', log, log] });
  const port = await until('meshikd to write its port file', () => {
    if (daemon.exitCode !== null) throw new Error(`meshikd exited with status ${daemon.exitCode} (tests/artifacts/web-meshikd.log)`);
    const s = fs.existsSync(portFile) && fs.readFileSync(portFile, 'utf8').trim();
    return s && Number(s) > 0 ? Number(s) : null;
  });
  const base = `http://127.0.0.1:${port}`;
  const get = async (p, token) => {
    const r = await fetch(base + p, { headers: token ? { Authorization: 'Bearer ' + token } : {} });
    if (!r.ok) throw new Error(`GET ${p}: ${r.status} ${await r.text()}`);
    return r.json();
  };
  const models = (await get('/v1/models')).models;
  const demo = models.find(m => m.name === 'demo-bar');
  if (!demo) throw new Error('meshikd --demo has no model named demo-bar: ' + JSON.stringify(models));
  const rest = (await get(`/v1/models/${demo.id}/mesh`)).positions;
  const lo = [0, 1, 2].map(k => Math.min(...rest.filter((_, i) => i % 3 === k)));
  const hi = [0, 1, 2].map(k => Math.max(...rest.filter((_, i) => i % 3 === k)));
  const diag = dist(lo, hi);
  const coordMax = Math.max(...rest.map(Math.abs)) + diag;
  // The page holds the float32 frame; the JSON pose is the same pose, so they
  // agree to float32 rounding (2^-24 relative, a few ulps of slack).
  const f32tol = coordMax * 8 * 2 ** -24;
  // Handles are hard constraints (soft_weight 0): the solve puts a handle
  // vertex exactly on its target, so the page sees it there to float32
  // rounding. Whole-pose comparisons with a pose the solver must converge
  // to (reset to rest) allow the solver's stopping tolerance instead.
  const pinTol = f32tol;
  const solverTol = 1e-3 * diag;

  // --- browser
  browser = await chromium.launch({
    executablePath: CHROMIUM, headless: true, timeout: 20000,
    args: ['--headless', '--no-sandbox', '--disable-gpu', '--no-first-run', '--disable-background-networking',
      '--disable-component-update', '--disable-sync', '--disable-quic'],
  });
  const pageErrors = [];
  const open = async (url) => {
    const ctx = await browser.newContext({ viewport: { width: 1280, height: 800 } });
    const page = await ctx.newPage();
    page.setDefaultTimeout(15000);
    page.on('pageerror', e => pageErrors.push(String(e)));
    page.on('requestfailed', r => pageErrors.push('request failed: ' + r.method() + ' ' + r.url() + ' (' + (r.failure() && r.failure().errorText) + ')'));
    await page.goto(url);
    await page.waitForFunction(() => window.meshik && window.meshik.ready);
    return page;
  };
  // The landing: the bare URL, as `make demo` prints it. With one model on
  // the server the page opens a session on it by itself and draws the mesh
  // with nothing clicked, names the first gesture, and a real click on the
  // mesh then a real drag of the gizmo's arrow pose it, with nothing else
  // clicked first. The time to the drawn mesh is printed; its 2 s goal is
  // measured by tests/bench/bench_web.sh (speed targets live in make bench:
  // here, under sanitizers or a loaded machine, it only has to be drawn,
  // within a bound that catches a page that waits for a click).
  {
    const L = await open(base + '/');
    const land = await L.evaluate(() => ({ id: meshik.state.sessionId, token: meshik.state.token, connected: meshik.state.connected,
      model: meshik.state.model && meshik.state.model.id, n: meshik.positions().length / 3, hash: location.hash,
      hint: document.querySelector('#landing-hint').hidden ? null : document.querySelector('#landing-hint').textContent }));
    await L.waitForFunction(() => meshik.state.firstMeshMs !== null, null, { timeout: 10000 }).catch(() => {});
    const drawnMs = await L.evaluate(() => meshik.state.firstMeshMs);
    const srvLand = land.id ? await get(`/v1/sessions/${land.id}`, land.token) : null;
    check('landing_opens_session', land.connected && land.model === demo.id && land.n === demo.vertices && srvLand
      && srvLand.model === demo.id && srvLand.role === 'owner' && land.hash.includes(land.id),
      'landing page: ' + JSON.stringify(land));
    check('landing_mesh_drawn', drawnMs !== null && drawnMs <= 10000, `first mesh drawn at ${drawnMs} ms after navigation start`);
    check('landing_hint', land.hint && /click the mesh/i.test(land.hint), `hint: ${JSON.stringify(land.hint)}`);
    await L.screenshot({ path: path.join(ART, 'web-landing.png') });
    const lt = await L.evaluate(() => meshik.clickTarget());
    if (!lt) throw new Error('landing: no vertex of the demo model is visible to click');
    await L.mouse.click(lt.x, lt.y);
    await until('the landing click to pin a vertex on the server', async () =>
      (await get(`/v1/sessions/${land.id}`, land.token)).handles.some(h => h.vertex === lt.vertex));
    const lax = await L.evaluate(([v, d]) => meshik.projectHandleAxis(v, 1, d), [lt.vertex, 0.01 * diag]);
    const llen = Math.hypot(lax.to.x - lax.from.x, lax.to.y - lax.from.y);
    const ldir = { x: (lax.to.x - lax.from.x) / llen, y: (lax.to.y - lax.from.y) / llen };
    const lgrab = { x: lax.from.x + ldir.x * 45, y: lax.from.y + ldir.y * 45 };
    await L.mouse.move(lgrab.x, lgrab.y);
    await L.mouse.down();
    for (let i = 1; i <= 10; i++) await L.mouse.move(lgrab.x + ldir.x * 6 * i, lgrab.y + ldir.y * 6 * i);
    await L.mouse.up();
    await L.evaluate(s => meshik.whenSolved(s), await L.evaluate(() => meshik.lastSeq()));
    const lh = (await get(`/v1/sessions/${land.id}`, land.token)).handles.find(h => h.vertex === lt.vertex);
    const lpose = (await get(`/v1/sessions/${land.id}/mesh`, land.token)).positions;
    const lmine = await L.evaluate(() => meshik.positions());
    const lrest = vec(rest, lt.vertex);
    check('landing_drag', lh && lh.position[1] - lrest[1] > 0.01 * diag && Math.abs(lh.position[0] - lrest[0]) < 1e-6 * diag
      && dist(vec(lpose, lt.vertex), lh.position) <= pinTol && maxDiff(lmine, lpose) <= f32tol,
      `handle ${JSON.stringify(lh)} (rest ${lrest}), page vs server ${maxDiff(lmine, lpose)}`);
    const hint2 = await L.evaluate(() => document.querySelector('#landing-hint').hidden ? null : document.querySelector('#landing-hint').textContent);
    check('landing_hint_next', hint2 && /second vertex/.test(hint2), `hint after one handle: ${JSON.stringify(hint2)}`);
    console.log(`# landing: page load to first drawn mesh ${drawnMs.toFixed(0)} ms (headless Chromium, software WebGL)`);
    await L.context().close();
  }

  const a = await open(base + '/#name=alice');
  check('loads', pageErrors.length === 0, pageErrors.join('; '));

  // Pick the demo model in the list and open a session with the button.
  const value = await a.$eval('#model-select', (sel, id) => [...sel.options].find(o => o.value === id)?.value, demo.id);
  check('lists_models', value === demo.id, `demo model ${demo.id} not in the page's model list`);
  await a.selectOption('#model-select', demo.id);
  await a.click('#btn-open');
  await a.waitForFunction(() => meshik.state.connected);
  const sessionId = await a.evaluate(() => meshik.state.sessionId);
  const token = await a.evaluate(() => meshik.state.token);
  const p0 = await a.evaluate(() => meshik.positions());
  check('first_pose', p0.length === rest.length && p0.length === demo.vertices * 3,
    `page has ${p0.length / 3} vertices, model ${demo.vertices}`);

  // A real mouse click on the canvas pins the vertex under the cursor.
  const target = await a.evaluate(() => meshik.clickTarget());
  if (!target) throw new Error('no vertex of the demo model is visible to click');
  await a.mouse.click(target.x, target.y);
  await until('the clicked vertex to become a handle on the server', async () =>
    (await get(`/v1/sessions/${sessionId}`, token)).handles.some(h => h.vertex === target.vertex));
  const h1 = target.vertex;
  pass('click_adds_handle');

  // Second handle: the vertex farthest from the first, through the hook.
  let h2 = 0;
  for (let v = 0; v < rest.length / 3; v++) if (dist(vec(rest, v), vec(rest, h1)) > dist(vec(rest, h2), vec(rest, h1))) h2 = v;
  await a.evaluate(v => meshik.addHandle(v), h2);
  const hs = await a.evaluate(() => meshik.handles());
  check('two_handles', hs.length === 2 && hs.some(h => h.vertex === h1) && hs.some(h => h.vertex === h2),
    JSON.stringify(hs));

  // Drag the clicked handle up by a quarter of the diagonal.
  const goal = vec(rest, h1).map((x, k) => x + (k === 1 ? 0.25 * diag : 0));
  await a.evaluate(([v, g]) => meshik.dragHandle(v, g), [h1, goal]);
  const compare = async (page, name, where) => {
    const srv = await get(`/v1/sessions/${sessionId}/mesh`, token);
    const mine = await page.evaluate(() => ({ pose: meshik.state.pose, p: meshik.positions() }));
    const d = maxDiff(mine.p, srv.positions);
    check(name, mine.pose === srv.pose && d <= f32tol,
      `${where}: page pose ${mine.pose} vs server ${srv.pose}, max |diff| ${d} > ${f32tol}`);
    return mine.p;
  };
  const p1 = await compare(a, 'pose_matches_server', 'after drag');
  // The second handle was pinned where the page showed that vertex, which is
  // the rest position only to within the solver's stopping tolerance: its
  // target is what the server holds for it.
  const srvHandles = (await get(`/v1/sessions/${sessionId}`, token)).handles;
  const t2 = srvHandles.find(h => h.vertex === h2);
  const e1 = dist(vec(p1, h1), goal), e2 = t2 ? dist(vec(p1, h2), t2.position) : Infinity;
  check('handle_at_target', e1 <= pinTol && e2 <= pinTol && t2 && dist(t2.position, vec(rest, h2)) <= solverTol,
    `dragged vertex ${e1} from its target, fixed vertex ${e2} from its target (tolerance ${pinTol}), ` +
    `its target ${t2 ? dist(t2.position, vec(rest, h2)) : 'missing'} from rest (tolerance ${solverTol})`);
  let followed = 0;
  for (let v = 0; v < rest.length / 3; v++) if (v !== h1 && dist(vec(p1, v), vec(rest, v)) > 0.01 * diag) followed++;
  check('mesh_follows', followed >= Math.min(10, rest.length / 3 - 2),
    `only ${followed} other vertices moved by more than 1% of the diagonal`);

  // Undo puts the handle back at rest (and the pose with it); redo re-applies.
  await a.evaluate(() => meshik.undo());
  const pu = await compare(a, 'undo_pose_matches_server', 'after undo');
  const eu = dist(vec(pu, h1), vec(rest, h1));
  await a.evaluate(() => meshik.redo());
  const pr = await compare(a, 'redo_pose_matches_server', 'after redo');
  const er = dist(vec(pr, h1), goal);
  check('undo_redo', eu <= pinTol && er <= pinTol, `after undo ${eu} from rest, after redo ${er} from target`);

  await a.click('#btn-frame');   // fit the bent bar into the view
  await a.waitForTimeout(300);  // a couple of frames so the HUD shows the rates
  await a.screenshot({ path: path.join(ART, 'web.png') });
  const hud = await a.evaluate(() => ({ solve: meshik.state.solveMs, rtt: meshik.state.rttMs, fps: meshik.state.fps }));
  check('stats', hud.solve !== null && hud.rtt > 0 && hud.fps > 0, JSON.stringify(hud));

  // The share box: an edit link (editor token) and a view link (viewer
  // token), the tokens the server handed out with the session; never the
  // owner's. The server says each is what the link claims.
  const tokens = await a.evaluate(() => meshik.state.tokens);
  const link = await a.evaluate(() => meshik.shareLink('editor'));
  const viewLink = await a.evaluate(() => meshik.shareLink('viewer'));
  const boxes = await a.evaluate(() => [document.querySelector('#share-edit').value, document.querySelector('#share-view').value]);
  const roleOf = async t => (await get(`/v1/sessions/${sessionId}`, t)).role;
  const [roleE, roleV, roleO] = [await roleOf(tokens.editor), await roleOf(tokens.viewer), await roleOf(token)];
  check('share_link', tokens.owner === token && link.includes(sessionId) && link.includes(tokens.editor) && !link.includes(token)
    && viewLink.includes(tokens.viewer) && !viewLink.includes(token) && boxes[0] === link && boxes[1] === viewLink
    && roleE === 'editor' && roleV === 'viewer' && roleO === 'owner',
    `edit link ${link}, view link ${viewLink}, boxes ${boxes}, roles ${roleE}/${roleV}/${roleO}`);
  const aView = await a.evaluate(() => ({ role: meshik.state.role, replica: document.querySelector('#replica').textContent,
    badge: !document.querySelector('#viewing').hidden, del: !document.querySelector('#btn-delete').hidden }));
  check('owner_page', aView.role === 'owner' && !aView.badge && aView.del && aView.replica.includes(REPLICA),
    'owner page: ' + JSON.stringify(aView));

  // Second person through the edit link.
  const b = await open(link + '&name=bob');
  await b.waitForFunction(() => meshik.state.connected);
  await b.waitForFunction(() => meshik.state.firstMeshMs !== null);
  const firstMeshMs = await b.evaluate(() => meshik.state.firstMeshMs);
  const pb = await b.evaluate(() => meshik.positions());
  const dab = maxDiff(pb, pr);
  check('share_sees_pose', dab <= f32tol, `second page's pose differs from the first's by ${dab}`);
  const aId = await a.evaluate(() => meshik.state.clientId);
  const bSees = await b.evaluate(() => meshik.clients());
  check('share_presence', bSees.some(c => c.id === aId && c.name === 'alice') && (await b.textContent('#presence')).includes('alice'),
    'second page presence: ' + JSON.stringify(bSees));
  await a.waitForFunction(() => document.querySelector('#presence').textContent.includes('bob'));
  pass('presence_join');
  const bView = await b.evaluate(() => ({ role: meshik.state.role, edit: meshik.canEdit(), badge: !document.querySelector('#viewing').hidden,
    del: !document.querySelector('#btn-delete').hidden, view: meshik.shareLink('viewer') }));
  check('editor_page', bView.role === 'editor' && bView.edit && !bView.badge && !bView.del && bView.view === '',
    'edit-link page: ' + JSON.stringify(bView));

  // Third person through the view link: watch-only.
  const w = await open(viewLink + '&name=vera');
  await w.waitForFunction(() => meshik.state.connected);
  const wView = await w.evaluate(() => ({ role: meshik.state.role, edit: meshik.canEdit(),
    replica: document.querySelector('#replica').textContent, del: !document.querySelector('#btn-delete').hidden,
    reset: document.querySelector('#btn-reset').disabled, rm: document.querySelectorAll('#handles .rm').length }));
  check('viewer_badge', (await w.isVisible('#viewing')) && (await w.textContent('#viewing')) === 'viewing'
    && wView.role === 'viewer' && !wView.edit && !wView.del && wView.reset && wView.rm === 0 && wView.replica.includes(REPLICA),
    'view-link page: ' + JSON.stringify(wView));

  // The first person drags again; the second sees it live.
  const goal2 = vec(rest, h1).map((x, k) => x + (k === 0 ? 0.15 * diag : 0));
  const poseA = await a.evaluate(([v, g]) => meshik.dragHandle(v, g), [h1, goal2]);
  await b.waitForFunction(p => meshik.state.pose >= p, poseA);
  const pb2 = await compare(b, 'share_sees_drag', 'second page after the first dragged');
  const hb = (await b.evaluate(() => meshik.handles())).find(h => h.vertex === h1);
  check('share_owner', hb && hb.owner === aId && dist(hb.position, goal2) <= pinTol && dist(vec(pb2, h1), goal2) <= pinTol,
    'second page sees handle ' + JSON.stringify(hb) + ', first client ' + aId);
  await w.waitForFunction(p => meshik.state.pose >= p, poseA);
  const pw = await compare(w, 'viewer_sees_drag', 'view-link page after the owner dragged');
  check('viewer_sees_drag_target', dist(vec(pw, h1), goal2) <= pinTol, `viewer's vertex ${dist(vec(pw, h1), goal2)} from the target`);

  // The viewer tries what an editor would: select the handle, a real mouse
  // drag where the gizmo's y arrow would be, a click on the mesh, Delete.
  // None of it reaches the server.
  const srvBefore = await get(`/v1/sessions/${sessionId}`, token);
  await w.click(`#handles li:has(.hv:text-is("v${h1}"))`);
  const wax = await w.evaluate(([v, d]) => meshik.projectHandleAxis(v, 1, d), [h1, 0.01 * diag]);
  const wlen = Math.hypot(wax.to.x - wax.from.x, wax.to.y - wax.from.y);
  const wdir = { x: (wax.to.x - wax.from.x) / wlen, y: (wax.to.y - wax.from.y) / wlen };
  const wgrab = { x: wax.from.x + wdir.x * 45, y: wax.from.y + wdir.y * 45 };
  await w.mouse.move(wgrab.x, wgrab.y);
  await w.mouse.down();
  for (let i = 1; i <= 10; i++) await w.mouse.move(wgrab.x + wdir.x * 6 * i, wgrab.y + wdir.y * 6 * i);
  await w.mouse.up();
  const wt = await w.evaluate(() => meshik.clickTarget());
  if (wt) await w.mouse.click(wt.x, wt.y);
  await w.keyboard.press('Delete');
  await w.waitForTimeout(600);  // time for anything sent to be solved and broadcast
  const srvAfter = await get(`/v1/sessions/${sessionId}`, token);
  const wState = await w.evaluate(() => ({ seq: meshik.lastSeq(), gizmo: meshik.state.dragging, errors: meshik.state.lastError }));
  check('viewer_cannot_drag', JSON.stringify(srvAfter.handles) === JSON.stringify(srvBefore.handles) && srvAfter.pose === srvBefore.pose
    && wState.seq === 0 && wt !== null,
    `server handles ${JSON.stringify(srvBefore.handles)} pose ${srvBefore.pose} -> ${JSON.stringify(srvAfter.handles)} pose ${srvAfter.pose}; ` +
    `viewer page sent ${wState.seq} updates, click target ${JSON.stringify(wt)}`);
  await w.click('#btn-frame');  // fit the pose into the view for the screenshot
  // An update forced past the page's own check: the server refuses it with
  // "forbidden" and the page shows that in the server's words.
  const forced = await w.evaluate(v => meshik.rawUpdate([{ vertex: v, position: [0, 0, 0] }]).then(() => null,
    e => ({ code: e.code, message: e.message })), h2);
  const wErr = await w.evaluate(() => ({ shown: !document.querySelector('#error').hidden, code: document.querySelector('#error-code').textContent,
    text: document.querySelector('#error-text').textContent, badge: !document.querySelector('#viewing').hidden }));
  const srvForced = await get(`/v1/sessions/${sessionId}`, token);
  check('viewer_forbidden_shown', forced && forced.code === 'forbidden' && forced.message && wErr.shown && wErr.code === 'forbidden'
    && wErr.text === forced.message && wErr.badge && JSON.stringify(srvForced.handles) === JSON.stringify(srvBefore.handles)
    && srvForced.pose === srvBefore.pose,
    `refusal ${JSON.stringify(forced)}, page ${JSON.stringify(wErr)}, server pose ${srvBefore.pose} -> ${srvForced.pose}`);
  await w.screenshot({ path: path.join(ART, 'web-viewer.png') });  // badge, replica, the refusal in words
  await w.context().close();

  await b.click('#btn-frame');
  await b.waitForTimeout(200);
  await b.screenshot({ path: path.join(ART, 'web-share.png') });

  // A share link with a wrong token: the server's refusal, in its words.
  const wrong = await fetch(`${base}/v1/sessions/${sessionId}`, { headers: { Authorization: 'Bearer wrong-token' } });
  const wrongErr = (await wrong.json()).error;
  const c = await open(`${base}/#session=${sessionId}&token=wrong-token&name=eve`);
  await c.waitForSelector('#error:not([hidden])');
  const cText = await c.textContent('#error-text');
  check('bad_token_shown', wrong.status === 401 && cText === wrongErr.message && !(await c.evaluate(() => meshik.state.connected)),
    `server said ${wrong.status} ${JSON.stringify(wrongErr)}, page shows "${cText}"`);
  await c.context().close();

  // A dropped connection comes back by itself with the whole state.
  const aOld = aId;
  await a.evaluate(() => meshik.dropConnection());
  await a.waitForFunction(old => meshik.state.connected && meshik.state.clientId !== old, aOld);
  await compare(a, 'reconnect_pose', 'after reconnecting');
  const owners = await a.evaluate(() => meshik.handles().map(h => h.owner + (h.owner === meshik.state.clientId ? '=me' : '')));
  check('reconnect_keeps_ownership', owners.length === 2 && owners.every(o => o.endsWith('=me')),
    'after reconnecting the handles this page made are owned by ' + owners.join(', '));
  const poseR = await a.evaluate(([v, g]) => meshik.dragHandle(v, g), [h1, goal]);
  const pR = await a.evaluate(() => meshik.positions());
  check('reconnect_drag', poseR > poseA && dist(vec(pR, h1), goal) <= pinTol,
    `after reconnecting, drag gave pose ${poseR} (before ${poseA}), vertex ${dist(vec(pR, h1), goal)} from target`);

  // A real mouse drag on the gizmo's y arrow moves the handle along y only.
  await a.click(`#handles li:has(.hv:text-is("v${h1}"))`);
  const before = (await a.evaluate(() => meshik.handles())).find(h => h.vertex === h1).position;
  const ax = await a.evaluate(([v, d]) => meshik.projectHandleAxis(v, 1, d), [h1, 0.01 * diag]);
  const len = Math.hypot(ax.to.x - ax.from.x, ax.to.y - ax.from.y);
  const dir = { x: (ax.to.x - ax.from.x) / len, y: (ax.to.y - ax.from.y) / len };
  const grab = { x: ax.from.x + dir.x * 45, y: ax.from.y + dir.y * 45 };
  await a.mouse.move(grab.x, grab.y);
  await a.mouse.down();
  for (let i = 1; i <= 10; i++) await a.mouse.move(grab.x + dir.x * 6 * i, grab.y + dir.y * 6 * i);
  await a.mouse.up();
  const seqAfter = await a.evaluate(() => meshik.lastSeq());
  await a.evaluate(s => meshik.whenSolved(s), seqAfter);
  const after = (await a.evaluate(() => meshik.handles())).find(h => h.vertex === h1).position;
  const pm = await compare(a, 'mouse_drag_pose', 'after a mouse drag of the gizmo');
  check('mouse_drag_gizmo', after[1] - before[1] > 0.01 * diag && Math.abs(after[0] - before[0]) < 1e-6 * diag
    && Math.abs(after[2] - before[2]) < 1e-6 * diag && dist(vec(pm, h1), after) <= pinTol,
    `handle went from ${before} to ${after}, vertex at ${vec(pm, h1)}`);

  // Exports.
  const obj = await a.evaluate(() => meshik.exportOBJ());
  const objV = obj.split('\n').filter(l => l.startsWith('v ')).flatMap(l => l.split(/\s+/).slice(1, 4).map(Number));
  const pa = await a.evaluate(() => meshik.positions());
  check('export_obj', maxDiff(objV, pa) <= f32tol, `OBJ has ${objV.length / 3} vertices, max |diff| ${maxDiff(objV, pa)}`);
  const glb = await a.evaluate(() => meshik.exportGLB());
  check('export_glb', glb.magic === 'glTF' && glb.bytes > demo.vertices * 12, JSON.stringify(glb));

  // Reset puts every handle back on the rest mesh: the demo's first example
  // is its reference, so the pose is the rest pose again.
  await a.click('#btn-reset');
  await a.waitForFunction(() => meshik.whenSolved(meshik.lastSeq()).then(() => true));
  const pz = await compare(a, 'reset_pose_matches_server', 'after reset');
  check('reset_to_rest', maxDiff(pz, rest) <= solverTol, `after reset the pose is ${maxDiff(pz, rest)} from rest`);

  // Removing the last handle is refused by the server (a component needs
  // one); the page says why in the server's words and keeps the handle.
  await a.evaluate(v => meshik.removeHandle(v), h2);
  const refused = await a.evaluate(v => meshik.removeHandle(v).then(() => null, e => e.message), h1);
  const wsErr = await a.evaluate(() => ({ shown: !document.querySelector('#error').hidden, text: document.querySelector('#error-text').textContent,
    handles: meshik.handles().map(h => h.vertex) }));
  check('ws_error_shown', refused && wsErr.shown && wsErr.text === refused && wsErr.handles.length === 1 && wsErr.handles[0] === h1,
    `refusal ${JSON.stringify(refused)}, page ${JSON.stringify(wsErr)}`);

  // A malformed OBJ upload: the page shows the server's own words.
  const bad = 'v 0 0 0\nv 1 0 0\nf 1 2 7\n';
  const fd = new FormData();
  fd.append('name', 'broken');
  fd.append('reference', new Blob([bad], { type: 'text/plain' }), 'broken.obj');
  const direct = await fetch(base + '/v1/models', { method: 'POST', body: fd });
  const expected = (await direct.json()).error;
  await a.click('#upload-box summary');
  await a.setInputFiles('input[name=reference]', { name: 'broken.obj', mimeType: 'text/plain', buffer: Buffer.from(bad) });
  await a.click('#btn-upload');
  await a.waitForSelector('#error:not([hidden])');
  const shown = await a.textContent('#error-text');
  check('error_shown', direct.status >= 400 && expected && expected.message && shown === expected.message,
    `server said ${direct.status} ${JSON.stringify(expected)}, page shows "${shown}"`);

  await a.screenshot({ path: path.join(ART, 'web-error.png') });

  // Uploads that work: an OBJ reference with one example (the bar stretched
  // by 10% along x), then the same two as Draco files, each through the form.
  const restMesh = await get(`/v1/models/${demo.id}/mesh`);
  const objOf = (sx) => {
    let o = '';
    for (let i = 0; i < rest.length; i += 3) o += `v ${rest[i] * sx} ${rest[i + 1]} ${rest[i + 2]}\n`;
    for (let i = 0; i < restMesh.triangles.length; i += 3)
      o += `f ${restMesh.triangles[i] + 1} ${restMesh.triangles[i + 1] + 1} ${restMesh.triangles[i + 2] + 1}\n`;
    return o;
  };
  const files = { ref: path.join(tmp, 'ref.obj'), ex: path.join(tmp, 'ex.obj') };
  fs.writeFileSync(files.ref, objOf(1));
  fs.writeFileSync(files.ex, objOf(1.1));
  const uploadVia = async (name, ref, examples) => {
    await a.fill('input[name=modelname]', name);
    await a.setInputFiles('input[name=reference]', ref);
    await a.setInputFiles('input[name=examples]', examples);
    await a.click('#btn-upload');
    await a.waitForFunction(n => (meshik.state.model && meshik.state.model.name === n && meshik.state.connected)
      || !document.querySelector('#error').hidden, name);
    const st = await a.evaluate(() => ({ model: meshik.state.model, session: meshik.state.sessionId, token: meshik.state.token,
      error: meshik.state.lastError && !document.querySelector('#error').hidden ? meshik.state.lastError.message : null }));
    if (st.error) return { error: st.error };
    const srv = (await get(`/v1/sessions/${st.session}/mesh`, st.token)).positions;
    const mine = await a.evaluate(() => meshik.positions());
    return { model: st.model, d: maxDiff(mine, srv) };
  };
  const up = await uploadVia('uploaded-obj', files.ref, [files.ex]);
  check('upload_obj', !up.error && up.model.vertices === demo.vertices && up.model.examples === 1 && up.d <= f32tol,
    JSON.stringify(up));
  const enc = '/usr/bin/draco_encoder';
  if (!fs.existsSync(enc)) {
    console.log(`SKIP ${T}_upload_draco: ${enc} is missing (Debian package draco)`);
  } else {
    for (const k of ['ref', 'ex']) {
      const r = spawnSync(enc, ['-i', files[k], '-o', files[k] + '.drc', '-qp', '16'], { timeout: 10000 });
      if (r.status !== 0) throw new Error('draco_encoder failed: ' + r.stderr);
    }
    const ud = await uploadVia('uploaded-drc', files.ref + '.drc', [files.ex + '.drc']);
    check('upload_draco', !ud.error && ud.model.vertices === demo.vertices && ud.model.examples === 1 && ud.d <= f32tol,
      JSON.stringify(ud));
  }
  // Only the owner deletes the session: the page asks first, then the
  // server forgets it.
  const own = await a.evaluate(() => ({ id: meshik.state.sessionId, token: meshik.state.token, role: meshik.state.role }));
  a.once('dialog', d => d.accept());
  await a.click('#btn-delete');
  await a.waitForFunction(() => meshik.state.sessionId === null);
  const gone = await fetch(`${base}/v1/sessions/${own.id}`, { headers: { Authorization: 'Bearer ' + own.token } });
  const aAfter = await a.evaluate(() => ({ del: !document.querySelector('#btn-delete').hidden, conn: document.querySelector('#conn').textContent,
    error: document.querySelector('#error').hidden ? null : document.querySelector('#error-text').textContent }));
  check('owner_deletes_session', own.role === 'owner' && gone.status === 404 && !aAfter.del && aAfter.conn === 'no session' && !aAfter.error,
    `owner ${JSON.stringify(own)}: GET after delete ${gone.status}, page ${JSON.stringify(aAfter)}`);
  check('no_page_errors', pageErrors.length === 0, pageErrors.join('; '));
  console.log(`# share link: page load to first drawn pose ${firstMeshMs.toFixed(0)} ms (headless Chromium, software WebGL)`);
}

try {
  await main();
} catch (e) {
  fail('run', e && e.message ? e.message.split('\n')[0] : String(e));
}
clearTimeout(watchdog);
await cleanup();
process.exit(failures ? 1 : 0);
