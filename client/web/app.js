// app.js - the meshik posing page.
//
// The page carries no solver: it shows the pose the server sends and turns
// the person's clicks and drags into handle edits over the session's
// WebSocket (proto.js). Its design, in short:
//   - The server's handle set is the truth. Our own edits are applied at once
//     on screen ("optimistic") and kept in a list by seq until a "solved"
//     message says the pose includes them (its seq), so a drag never snaps
//     back while a solve is in flight; everyone else's handles and drags come
//     from the server, drawn in their owner's colour.
//   - A drag sends at most one "update" per animation frame (the latest
//     gizmo position); the server coalesces the rest.
//   - Undo/redo keep edits as per-vertex before/after pairs and replay them
//     as "update" messages, so undoing my edit never clobbers another
//     person's handles in a shared session.
//   - Roles (PROTOCOL.md): a session has an owner, editor and viewer token.
//     The welcome's "role" decides what the page offers: a viewer's page is
//     watch-only (no handle creation, drag, removal, undo or reset; a
//     "viewing" badge), an owner's also offers deleting the session. The
//     server enforces the same (a viewer's update is answered with a
//     "forbidden" error, shown in its words). The share box offers an edit
//     link (editor token) and a view link (viewer token), as far as this
//     page knows them: the creator's page gets all three tokens (and keeps
//     them in localStorage for reloads); a page opened from a link knows
//     only its own.
//   - Ids (models, sessions, clients) are opaque strings: never parsed.
//   - window.meshik is a small hook for tests and the console: it drives the
//     same code paths as the mouse (addHandle, dragHandle, ...).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { TransformControls } from 'three/addons/controls/TransformControls.js';
import { OBJExporter } from 'three/addons/exporters/OBJExporter.js';
import { GLTFExporter } from 'three/addons/exporters/GLTFExporter.js';
import { api, Session, MeshikError, closeText } from './proto.js';
import { initReview } from './review.js';

// The model list is asked for before anything else (WebGL's set-up below
// takes a while in software): the landing needs it to open a session.
const firstModels = api('/v1/models');
firstModels.catch(() => {});  // its error is shown where it is awaited

const $ = id => document.getElementById(id);

const state = {
  models: [],
  model: null,          // summary of the model being posed
  sessionId: null, token: null, mode: null,
  role: null,           // our token's role: 'owner' | 'editor' | 'viewer' (the welcome's; null before)
  tokens: {},           // role -> token, the ones this page knows (share links)
  replica: null,        // the meshikd replica serving our connection (the welcome's)
  clientId: null,
  clients: new Map(),   // id -> {id, name}
  handles: new Map(),   // vertex -> {position: [x,y,z], owner}
  pose: 0, weights: [], solveMs: null, rttMs: null, iterations: null, converged: null,
  regionWeights: null,  // a session with regions: K rows of example weights (solved messages)
  regionLabels: null,   // each vertex's dominant region (GET /v1/sessions/{id}), for regionKey
  regionKey: '',        // the handle vertex set the labels are for
  fps: 0, posesPerSec: 0,
  selected: null,       // vertex whose handle carries the gizmo
  dragging: null,       // vertex being dragged by us
  connected: false,
  firstMeshMs: null,    // ms from navigation start to the first pose drawn
  poseWorkMs: null,
  timings: { script: performance.now() },  // ms since navigation start, for benchmarks     // main-thread ms the last pose took to take in (not drawing)
  lastError: null,      // {code, message} last shown to the person
};

let session = null;
let serverHandles = [];        // handle list of the latest solved/welcome
let optimistic = [];           // [{seq, set: [{vertex, position}], remove: [v]}], ours, not yet solved
let undoStack = [], redoStack = [];
let pendingDrag = null;        // {vertex, position} to send on the next frame
const myIds = new Set();       // our client ids in this session, over reconnects
const activeAt = new Map();    // client id -> when a pose last answered one of its edits
const rttSamples = [];         // the last 1000 round trips, ms (for benchmarks)
let ackSeq = 0;                // our latest seq a solved pose included
let waiters = [];              // [{seq, resolve, reject}] for window.meshik
let positions = null;          // Float32Array, current pose
let dirty = true;              // the view needs drawing (drawn on demand, not every frame)
const redraw = () => { dirty = true; };
let triangles = null;          // Uint32Array
let restPositions = null;      // reference positions, Float32Array

// ------------------------------------------------------------------ roles

// A viewer's page only watches; an unknown role (an older daemon) edits and
// lets the server decide.
const canEdit = () => state.role !== 'viewer';
const VIEW_ONLY = 'this page was opened from a view link: it can watch the session but not move its handles (an edit link can)';

// ---------------------------------------------------------------- colours

function clientColour(id) {
  if (!id) return '#9aa4b2';
  const m = /(\d+)$/.exec(id);
  let h = 0;
  if (m) h = (Number(m[1]) * 137.508 + 25) % 360;
  else for (const ch of id) h = (h * 31 + ch.charCodeAt(0)) % 360;
  return `hsl(${h.toFixed(0)}, 80%, 58%)`;
}

// ------------------------------------------------------------------ scene

const viewport = $('viewport');
let renderer = null;
try {
  renderer = new THREE.WebGLRenderer({ antialias: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  renderer.domElement.id = 'view';
  viewport.appendChild(renderer.domElement);
} catch (e) {
  renderer = null;
  const div = document.createElement('div');
  div.id = 'view';
  div.className = 'no-webgl';
  div.textContent = 'This browser cannot draw WebGL, so the mesh is not shown; sessions still work.';
  viewport.appendChild(div);
}
const canvas = $('view');
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1b1f27);
const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
camera.position.set(3, 2, 4);
scene.add(new THREE.HemisphereLight(0xdfe8ff, 0x30343c, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 2.2);
sun.position.set(3, 5, 4);
scene.add(sun);
const fill = new THREE.DirectionalLight(0x88aaff, 0.6);
fill.position.set(-4, 1, -3);
scene.add(fill);
let grid = null;

const orbit = new OrbitControls(camera, canvas);
orbit.enableDamping = false;
orbit.addEventListener('change', redraw);
const transform = new TransformControls(camera, canvas);
transform.setSize(0.8);
transform.addEventListener('change', redraw);
scene.add(transform.getHelper());
const dragProxy = new THREE.Object3D();
scene.add(dragProxy);

const geometry = new THREE.BufferGeometry();
const surface = new THREE.Mesh(geometry, new THREE.MeshStandardMaterial({
  color: 0xc9d3e0, roughness: 0.65, metalness: 0.05, side: THREE.DoubleSide,
  polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
}));
surface.name = 'meshik-pose';
const wire = new THREE.Mesh(geometry, new THREE.MeshBasicMaterial({
  color: 0x0b0e13, wireframe: true, transparent: true, opacity: 0.18,
}));
scene.add(surface, wire);
const markers = new THREE.Group();
scene.add(markers);
let markerRadius = 0.03;
const markerGeometry = new THREE.SphereGeometry(1, 16, 12);
// The shaders compile now, while the model and session download, not in
// the first frame (in software WebGL that is the slowest step of a load).
if (renderer) renderer.compileAsync(scene, camera).catch(() => {});
surface.visible = wire.visible = false;

function resize() {
  const w = viewport.clientWidth, h = viewport.clientHeight;
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
  if (renderer) renderer.setSize(w, h, true);
  redraw();
}
new ResizeObserver(resize).observe(viewport);
resize();

// Fits the camera to the current pose. `initial` (a new mesh): from the
// default direction, and sizes the markers and the floor grid to the rest
// pose; otherwise keeps the direction the person is looking from.
function frameCamera(initial) {
  if (!positions) return;
  geometry.computeBoundingBox();
  const box = geometry.boundingBox, c = new THREE.Vector3(), size = new THREE.Vector3();
  box.getCenter(c);
  box.getSize(size);
  const r = Math.max(size.length() / 2, 1e-6);
  const dist = r / Math.sin(THREE.MathUtils.degToRad(camera.fov / 2)) * 1.05;
  const dir = initial ? new THREE.Vector3(0.3, 0.4, 1).normalize()
    : camera.position.clone().sub(orbit.target).normalize();
  camera.position.copy(c).add(dir.multiplyScalar(dist));
  camera.near = dist / 100;
  camera.far = dist * 100;
  camera.updateProjectionMatrix();
  orbit.target.copy(c);
  orbit.update();
  if (initial) {
    markerRadius = r * 0.025;
    if (grid) scene.remove(grid);
    grid = new THREE.GridHelper(r * 4, 20, 0x3a4252, 0x2a303b);
    grid.position.set(c.x, box.min.y - r * 0.02, c.z);
    scene.add(grid);
    sun.position.copy(c).add(new THREE.Vector3(r * 3, r * 5, r * 4));
  }
  redraw();
}

function setMesh(pos, tris) {
  restPositions = Float32Array.from(pos);
  positions = Float32Array.from(pos);
  triangles = Uint32Array.from(tris);
  geometry.setIndex(new THREE.BufferAttribute(triangles, 1));
  const attr = new THREE.BufferAttribute(positions, 3);
  attr.setUsage(THREE.DynamicDrawUsage);
  geometry.setAttribute('position', attr);
  geometry.computeVertexNormals();
  geometry.computeBoundingSphere();
  surface.visible = true;
  // Edges cost as much again to draw; big meshes start without them.
  $('wireframe').checked = triangles.length / 3 <= 10000;
  wire.visible = $('wireframe').checked;
  frameCamera(true);
}

function setPositions(p) {
  if (!positions || p.length !== positions.length) {
    showError(new MeshikError('mismatch', 'the server sent ' + p.length / 3 + ' vertices, the mesh has ' + (positions ? positions.length / 3 : 0)));
    return;
  }
  positions.set(p);
  const attr = geometry.getAttribute('position');
  attr.needsUpdate = true;
  geometry.computeVertexNormals();
  geometry.computeBoundingSphere();  // raycasting tests against it
  if (review) review.afterPositions(positions);  // note pins follow the pose shown
  redraw();
}

function vertexPosition(v) {
  return [positions[3 * v], positions[3 * v + 1], positions[3 * v + 2]];
}

// --------------------------------------------------------------- handles

// Our view of the handle set: the server's latest, then our own edits that
// it has not answered yet.
function rebuildHandles() {
  const h = new Map();
  // Handles we made on an earlier connection (before a reconnect) are ours.
  for (const s of serverHandles)
    h.set(s.vertex, { position: s.position.slice(), owner: myIds.has(s.owner) ? state.clientId : s.owner });
  for (const e of optimistic) {
    for (const s of e.set) h.set(s.vertex, { position: s.position.slice(), owner: state.clientId });
    for (const v of e.remove) h.delete(v);
  }
  if (pendingDrag && h.has(pendingDrag.vertex)) h.get(pendingDrag.vertex).position = pendingDrag.position.slice();
  if (state.dragging !== null && h.has(state.dragging)) {
    h.get(state.dragging).position = dragProxy.position.toArray();
  }
  state.handles = h;
  if (state.selected !== null && !h.has(state.selected)) select(null);
  drawHandles();
}

// Markers are rebuilt on every pose, so their materials are cached (one per
// owner colour and selection state): a fresh material each time would make
// three.js compile and drop shader programs all the time.
const markerMaterials = new Map();
function markerMaterial(owner, selected) {
  const key = (owner || '') + (selected ? '*' : '');
  let m = markerMaterials.get(key);
  if (!m) {
    const c = new THREE.Color(clientColour(owner));
    m = new THREE.MeshStandardMaterial({ color: c, emissive: c, emissiveIntensity: selected ? 0.9 : 0.35, roughness: 0.4 });
    markerMaterials.set(key, m);
  }
  return m;
}

function drawHandles() {
  markers.clear();
  for (const [v, h] of state.handles) {
    const mine = h.owner === state.clientId;
    const m = new THREE.Mesh(markerGeometry, markerMaterial(h.owner, v === state.selected));
    m.position.fromArray(h.position);
    m.scale.setScalar(markerRadius * (v === state.selected ? 1.35 : 1) * (mine ? 1 : 0.9));
    m.userData.vertex = v;
    markers.add(m);
  }
  redraw();
  renderHandleList();
}

// Selects handle v (highlighted, listed); an editor's page also puts the
// gizmo on it, a viewer's never does (nothing to drag).
function select(v) {
  state.selected = v;
  if (v === null || !state.handles.has(v)) {
    state.selected = null;
    transform.detach();
  } else if (!canEdit()) {
    transform.detach();
  } else {
    dragProxy.position.fromArray(state.handles.get(v).position);
    transform.attach(dragProxy);
  }
  drawHandles();
}

// Sends one edit ([{vertex, before, after}], positions or null) in the
// direction `which`, applying it on screen at once. Returns its seq.
function applyEdit(edit, which) {
  if (!session || !state.connected) throw new MeshikError('closed', 'not connected to a session');
  if (!canEdit()) throw new MeshikError('forbidden', VIEW_ONLY);
  const set = [], remove = [];
  for (const c of edit) {
    if (c[which]) set.push({ vertex: c.vertex, position: c[which].slice() });
    else remove.push(c.vertex);
  }
  const seq = session.update(set, remove);
  edit.seq = seq;
  optimistic.push({ seq, set, remove });
  rebuildHandles();
  return seq;
}

function commit(edit) {
  edit = review.mirrorEdit(edit);  // the mirror toggle: mirror vertices follow
  const seq = applyEdit(edit, 'after');
  undoStack.push(edit);
  redoStack = [];
  renderButtons();
  return seq;
}

function addHandle(v) {
  if (!positions) throw new MeshikError('no_model', 'open a model first');
  if (!Number.isInteger(v) || v < 0 || v >= positions.length / 3)
    throw new MeshikError('bad_vertex', 'vertex ' + v + ' is not in the mesh');
  if (state.handles.has(v)) { select(v); return null; }
  const seq = commit([{ vertex: v, before: null, after: vertexPosition(v) }]);
  select(v);
  return seq;
}

function removeHandle(v) {
  const h = state.handles.get(v);
  if (!h) return null;
  return commit([{ vertex: v, before: h.position.slice(), after: null }]);
}

function moveHandle(v, before, after) {
  return commit([{ vertex: v, before: before.slice(), after: after.slice() }]);
}

function undo() {
  const e = undoStack.pop();
  if (!e) return null;
  redoStack.push(e);
  renderButtons();
  return applyEdit(e, 'before');
}

function redo() {
  const e = redoStack.pop();
  if (!e) return null;
  undoStack.push(e);
  renderButtons();
  return applyEdit(e, 'after');
}

// Reset: every handle (everyone's) back to where its vertex is on the rest
// mesh, so the pose returns to rest; undoable as one edit. (Handles stay:
// the server needs at least one per connected component.)
function reset() {
  if (!state.handles.size) return null;
  const edit = [...state.handles].map(([v, h]) => ({
    vertex: v, before: h.position.slice(), after: [restPositions[3 * v], restPositions[3 * v + 1], restPositions[3 * v + 2]],
  }));
  return commit(edit);
}

// The server refused update `seq`: the edit it carried never happened, so it
// leaves the undo and redo stacks.
function forgetEdit(seq) {
  undoStack = undoStack.filter(e => e.seq !== seq);
  redoStack = redoStack.filter(e => e.seq !== seq);
  renderButtons();
}

// ------------------------------------------------------------------ drags

let dragBefore = null;
transform.addEventListener('dragging-changed', e => {
  orbit.enabled = !e.value;
  if (e.value) {
    if (state.selected === null || !canEdit()) return;
    state.dragging = state.selected;
    dragBefore = state.handles.get(state.selected).position.slice();
    pressDragged = true;
  } else if (state.dragging !== null) {
    const v = state.dragging, after = dragProxy.position.toArray();
    pendingDrag = null;
    state.dragging = null;
    // The last position goes out as the undoable edit (it also carries the
    // final position the streamed updates may have skipped); a press on the
    // gizmo that moved nothing is no edit.
    if (after.some((x, k) => x !== dragBefore[k])) moveHandle(v, dragBefore, after);
    else rebuildHandles();
  }
});
transform.addEventListener('objectChange', () => {
  if (state.dragging === null) return;
  pendingDrag = { vertex: state.dragging, position: dragProxy.position.toArray() };
  const h = state.handles.get(state.dragging);
  if (h) h.position = pendingDrag.position.slice();
  const m = markers.children.find(c => c.userData.vertex === state.dragging);
  if (m) m.position.copy(dragProxy.position);
  redraw();
});

// Streams the latest drag position, at most once per animation frame.
function flushDrag() {
  if (!pendingDrag || !session || !state.connected) return;
  if (!canEdit()) { pendingDrag = null; return; }
  const d = pendingDrag;
  pendingDrag = null;
  const set = review.mirrorSet([{ vertex: d.vertex, position: d.position }]);
  const seq = session.update(set, []);
  optimistic.push({ seq, set, remove: [] });
}

// ------------------------------------------------------------------ picking

const raycaster = new THREE.Raycaster();
function ndcOf(clientX, clientY) {
  const r = canvas.getBoundingClientRect();
  return new THREE.Vector2(((clientX - r.left) / r.width) * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
}

// The vertex a click at (clientX, clientY) picks: of the first triangle the
// ray hits, the corner nearest the hit point. -1 if the ray misses.
function pickAt(clientX, clientY) {
  if (!positions) return -1;
  raycaster.setFromCamera(ndcOf(clientX, clientY), camera);
  const hits = raycaster.intersectObject(surface, false);
  if (!hits.length || !hits[0].face) return -1;
  const { a, b, c } = hits[0].face, p = hits[0].point;
  let best = -1, bestD = Infinity;
  for (const v of [a, b, c]) {
    const d = p.distanceToSquared(new THREE.Vector3(positions[3 * v], positions[3 * v + 1], positions[3 * v + 2]));
    if (d < bestD) { bestD = d; best = v; }
  }
  return best;
}

function markerAt(clientX, clientY) {
  raycaster.setFromCamera(ndcOf(clientX, clientY), camera);
  const hits = raycaster.intersectObjects(markers.children, false);
  return hits.length ? hits[0].object.userData.vertex : null;
}

// Screen (client) coordinates of vertex v.
function project(v) {
  const r = canvas.getBoundingClientRect();
  const p = new THREE.Vector3(...vertexPosition(v)).project(camera);
  return { x: r.left + (p.x + 1) / 2 * r.width, y: r.top + (1 - p.y) / 2 * r.height };
}

let pressAt = null, pressDragged = false;
canvas.addEventListener('pointerdown', e => {
  if (e.button !== 0) return;
  pressAt = { x: e.clientX, y: e.clientY };
  pressDragged = transform.dragging;
});
canvas.addEventListener('pointerup', e => {
  if (e.button !== 0 || !pressAt) return;
  const moved = Math.hypot(e.clientX - pressAt.x, e.clientY - pressAt.y);
  pressAt = null;
  if (moved > 4 || pressDragged || transform.dragging) return;
  try {
    const hv = markerAt(e.clientX, e.clientY);
    if (hv !== null) { select(hv); return; }
    if (!canEdit()) { select(null); return; }  // watching: a click pins nothing
    const v = pickAt(e.clientX, e.clientY);
    if (v < 0) { select(null); return; }
    addHandle(v);
  } catch (err) { showError(err); }
});

window.addEventListener('keydown', e => {
  if (e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement) return;
  const editKey = e.key === 'Delete' || e.key === 'Backspace' || ((e.ctrlKey || e.metaKey) && /^[zy]$/i.test(e.key));
  if (editKey && !canEdit()) return;  // watching: the editing keys do nothing
  try {
    if ((e.key === 'Delete' || e.key === 'Backspace') && state.selected !== null) removeHandle(state.selected);
    else if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === 'z' && !e.shiftKey) undo();
    else if ((e.ctrlKey || e.metaKey) && (e.key.toLowerCase() === 'y' || (e.key.toLowerCase() === 'z' && e.shiftKey))) redo();
    else if (e.key === 'Escape') select(null);
    else if (e.key === 'f') frameCamera(false);
    else if (e.key === 'w') { $('wireframe').checked = !$('wireframe').checked; wire.visible = positions !== null && $('wireframe').checked; redraw(); }
    else return;
    e.preventDefault();
  } catch (err) { showError(err); }
});

// ------------------------------------------------------------- messages

function settle(seq, err) {
  waiters = waiters.filter(w => {
    if (err ? w.seq === seq : w.seq <= seq) { err ? w.reject(err) : w.resolve(state.pose); return false; }
    return true;
  });
}

// Until the reference mesh is in, the welcome (and any pose after it) is
// held: the latest pose, handles and weights ride on the held welcome.
let meshReady = false, heldWelcome = null;

function onWelcome(msg, pos) {
  state.timings.welcome = performance.now();
  if (!meshReady) { heldWelcome = [msg, pos]; return; }
  // The welcome's role decides what this page offers (GET /v1/sessions/{id}
  // gave a first answer before the connection).
  if (typeof msg.role === 'string') setRole(msg.role);
  state.replica = typeof msg.replica === 'string' && msg.replica ? msg.replica : null;
  state.clientId = msg.client;
  myIds.add(msg.client);
  state.connected = true;
  state.pose = msg.pose;
  state.weights = msg.weights || [];
  state.clients = new Map((msg.clients || []).map(c => [c.id, c]));
  serverHandles = msg.handles || [];
  optimistic = [];
  if (review.viewingPast()) review.hold(pos); else setPositions(pos);
  if (myIds.size === 1) frameCamera(true);  // the first pose of a session we join (not a reconnect)
  rebuildHandles();
  renderAll();
  review.onPose();
}

let posesThisSecond = 0;
function onSolved(msg, pos, rtt) {
  if (!meshReady) {
    if (heldWelcome) {
      const w = heldWelcome[0];
      w.pose = msg.pose;
      if (msg.handles) w.handles = msg.handles;
      if (msg.weights) w.weights = msg.weights;
      heldWelcome[1] = pos;
    }
    return;
  }
  state.pose = msg.pose;
  if (msg.weights) state.weights = msg.weights;
  if (typeof msg.solve_ms === 'number') state.solveMs = msg.solve_ms;
  if (typeof msg.iterations === 'number') state.iterations = msg.iterations;
  state.converged = msg.converged === undefined ? null : !!msg.converged;
  if (rtt !== null) {
    state.rttMs = rtt;
    rttSamples.push(rtt);
    if (rttSamples.length > 1000) rttSamples.shift();
  }
  if (msg.handles) serverHandles = msg.handles;
  state.regionWeights = Array.isArray(msg.region_weights) ? msg.region_weights : null;
  const now = performance.now();
  for (const ans of msg.answers || []) if (ans && ans.client) activeAt.set(ans.client, now);
  optimistic = optimistic.filter(o => o.seq > (msg.seq || 0));
  ackSeq = Math.max(ackSeq, msg.seq || 0);
  posesThisSecond++;
  const t0 = performance.now();
  if (review.viewingPast()) review.hold(pos);  // the timeline shows a past pose: live ones wait
  else setPositions(pos);
  review.onPose();
  rebuildHandles();
  renderStats();
  renderWeights();
  renderRegions();
  state.poseWorkMs = performance.now() - t0;
  settle(msg.seq || 0, null);
}

function onSessionError(err, seq) {
  // The server says this token may not edit: watch from now on.
  if (err.code === 'forbidden') setRole('viewer');
  // The server refused our update `seq`: drop its on-screen effect.
  if (seq) {
    optimistic = optimistic.filter(o => o.seq !== seq);
    forgetEdit(seq);
  }
  rebuildHandles();
  showError(err);
  if (seq) settle(seq, err);
}

function onJoin(c) {
  state.clients.set(c.id, c);
  renderPresence();
}
function onLeave(id) {
  state.clients.delete(id);
  renderPresence();
}
// A dropped connection (not one we closed, not a refused token, not a
// deleted session) is retried a few times with growing delays; the welcome
// of the new connection carries the whole state, so nothing is lost.
let retries = 0, retryTimer = null;
function onClose(code, reason) {
  const s = session;
  state.connected = false;
  for (const w of waiters) w.reject(new MeshikError('closed', 'connection closed'));
  waiters = [];
  pendingDrag = null;
  if (s.closing || deleting) { renderPresence(); renderButtons(); return; }
  // The daemon closes a connection it has heard nothing from for a while
  // (1001 "idle timeout"; a browser cannot send WebSocket pings), even one
  // that is only watching: that one comes straight back.
  const idle = code === 1001 && /idle/i.test(reason || '');
  if (idle) retries = 0;
  const final = !idle && (code === 1008 || code === 1001 || code === 1002 || code === 1003 || retries >= 5);
  if (final) {
    showError(new MeshikError('closed', 'session connection closed: ' + closeText(code, reason)));
  } else {
    const delay = 500 * 2 ** retries++;
    retryTimer = setTimeout(() => { retryTimer = null; if (session === s) connect(); }, delay);
  }
  renderPresence();
  renderButtons();
}

function connect() {
  optimistic = [];
  ackSeq = 0;
  // Messages still arriving on a connection we have replaced are dropped.
  let s = null;
  const only = fn => (...args) => { if (session === s) fn(...args); };
  s = session = new Session({ id: state.sessionId, token: state.token, name: myName() },
    { onWelcome: only(onWelcome), onSolved: only(onSolved), onJoin: only(onJoin), onLeave: only(onLeave),
      onError: only(onSessionError), onClose: only(onClose), onNote: only(n => review.onNote(n)) });
  session.opened.then(() => { retries = 0; }, () => {});
  return session;
}

// -------------------------------------------------------------- sessions

function myName() {
  const n = $('name').value.trim() || 'guest';
  try { localStorage.setItem('meshik.name', n); } catch (e) { /* private mode */ }
  return n;
}

// Sets our role (from GET /v1/sessions/{id}, the welcome, or a "forbidden"
// refusal). Becoming a viewer drops any drag in progress and the gizmo.
function setRole(role) {
  if (role === state.role) return;
  state.role = role;
  if (state.token && role) state.tokens[role] = state.token;
  if (!canEdit()) {
    pendingDrag = null;
    state.dragging = null;
    transform.detach();
    orbit.enabled = true;
  }
  renderAll();
}

// The tokens this page knows for session id: the creator's page stored all
// three (savedTokens); otherwise only `token`, under its role.
function tokensKey(id) { return 'meshik.tokens.' + id; }
function savedTokens(id, token) {
  try {
    const t = JSON.parse(localStorage.getItem(tokensKey(id)) || 'null');
    if (t && typeof t === 'object' && Object.values(t).includes(token)) return t;
  } catch (e) { /* private mode or junk */ }
  return null;
}
function saveTokens(id, tokens) {
  try { localStorage.setItem(tokensKey(id), JSON.stringify(tokens)); } catch (e) { /* private mode */ }
}

// Closes this page's connection to its session (the session itself lives on).
function leaveSession() {
  if (session) { session.close(); session = null; }
  if (retryTimer) { clearTimeout(retryTimer); retryTimer = null; }
  retries = 0;
  state.connected = false;
}

// A model's summary and reference mesh, fetched once for the model last
// asked for (models never change; the landing asks before its session
// exists, so both downloads overlap the session's creation).
let modelFetch = null;
function modelData(id) {
  if (!modelFetch || modelFetch.id !== id) {
    const p = Promise.all([api(`/v1/models/${encodeURIComponent(id)}`), api(`/v1/models/${encodeURIComponent(id)}/mesh`)]);
    modelFetch = { id, p };
    p.catch(() => { if (modelFetch && modelFetch.p === p) modelFetch = null; });
  }
  return modelFetch.p;
}

// known: what the server said of the session when it created it ({model,
// mode, role}), so that a page that just made it need not ask again.
async function openSession(id, token, known = null) {
  leaveSession();
  undoStack = []; redoStack = []; optimistic = []; serverHandles = [];
  myIds.clear();
  select(null);
  state.timings.open = performance.now();
  // The session's own answer first: a wrong token or a gone session gets
  // the server's words here (a refused WebSocket only says "closed").
  const info = known || await api(`/v1/sessions/${encodeURIComponent(id)}`, { token });
  state.sessionId = id; state.token = token; state.mode = info.mode;
  state.replica = null;
  state.role = null;
  state.tokens = savedTokens(id, token) || {};
  setRole(typeof info.role === 'string' ? info.role : null);
  meshReady = false;
  heldWelcome = null;
  connect();  // while the mesh downloads; its welcome waits for the mesh
  const [summary, mesh] = await modelData(info.model);
  state.model = summary;
  if ([...$('model-select').options].some(o => o.value === summary.id)) $('model-select').value = summary.id;
  state.timings.mesh = performance.now();
  setMesh(mesh.positions, mesh.triangles);
  meshReady = true;
  if (heldWelcome) { const [m, p] = heldWelcome; heldWelcome = null; onWelcome(m, p); }
  history.replaceState(null, '', '#' + new URLSearchParams({ session: id, token }));
  renderAll();
  review.onSession();  // the timeline's range, the notes, the mirror map
  await session.opened;
  await new Promise((resolve, reject) => {
    const t = setInterval(() => {
      if (state.connected) { clearInterval(t); resolve(); }
      else if (!session || session.ws.readyState >= WebSocket.CLOSING) { clearInterval(t); reject(new MeshikError('closed', 'the session closed before it welcomed us')); }
    }, 10);
  });
}

async function createSession(modelId, mode) {
  // The page leaves the session it shows at once: until the new one
  // welcomes it, it is connected to none (not still to the old one). If the
  // server refuses the new one, the page goes back to the old.
  const prev = state.sessionId && state.token ? [state.sessionId, state.token] : null;
  leaveSession();
  renderButtons();
  let s;
  try {
    s = await api('/v1/sessions', { json: { model: modelId, mode } });
  } catch (err) {
    if (prev) openSession(...prev).catch(showError);
    throw err;
  }
  // The only time the server hands out the editor's and viewer's tokens.
  if (s.tokens && typeof s.tokens === 'object') saveTokens(s.id, s.tokens);
  await openSession(s.id, s.token, typeof s.model === 'string' && typeof s.mode === 'string' ? s : null);
  return s;
}

// The link that opens this session with `role`'s token ('editor': the edit
// link, 'viewer': the view link), '' if this page does not know that token.
function shareLink(role = 'editor') {
  const token = state.sessionId && state.tokens[role];
  if (!token) return '';
  return `${location.origin}/#${new URLSearchParams({ session: state.sessionId, token })}`;
}

// Owner only: ends the session for everyone (their connections close).
let deleting = false;
async function deleteSession() {
  if (!state.sessionId || state.role !== 'owner') throw new MeshikError('forbidden', 'only the owner\'s page can delete the session');
  if (!confirm('Delete this session for everyone in it?')) return false;
  const id = state.sessionId;
  deleting = true;
  try {
    await api(`/v1/sessions/${encodeURIComponent(id)}`, { method: 'DELETE', token: state.token });
  } catch (e) {
    deleting = false;
    throw e;
  }
  if (session) { session.close(); session = null; }
  if (retryTimer) { clearTimeout(retryTimer); retryTimer = null; }
  try { localStorage.removeItem(tokensKey(id)); } catch (e) { /* private mode */ }
  Object.assign(state, { sessionId: null, token: null, role: null, tokens: {}, replica: null, connected: false, clientId: null });
  state.clients = new Map();
  serverHandles = []; optimistic = []; undoStack = []; redoStack = [];
  select(null);
  rebuildHandles();
  history.replaceState(null, '', location.pathname);
  deleting = false;
  renderAll();
  return true;
}

let modelsAsked = false;
async function refreshModels(selectId) {
  const r = modelsAsked ? await api('/v1/models') : await firstModels;
  modelsAsked = true;
  state.models = r.models || [];
  const sel = $('model-select');
  sel.textContent = '';
  for (const m of state.models) {
    const o = document.createElement('option');
    o.value = m.id;
    o.textContent = `${m.name || m.id} — ${m.vertices} v, ${m.examples} ex`;
    sel.appendChild(o);
  }
  if (!state.models.length) {
    const o = document.createElement('option');
    o.textContent = 'no models yet: upload one';
    o.disabled = true;
    sel.appendChild(o);
  }
  if (selectId) sel.value = selectId;
  renderButtons();
}

async function uploadModel(form) {
  const ref = form.reference.files[0];
  if (!ref) throw new MeshikError('bad_request', 'choose a reference mesh file (OBJ or Draco)');
  const fd = new FormData();
  fd.append('name', form.modelname.value.trim() || ref.name.replace(/\.[^.]*$/, ''));
  const part = f => /\.drc$/i.test(f.name) ? new Blob([f], { type: 'application/x-draco' }) : f;
  fd.append('reference', part(ref), ref.name);
  for (const f of form.examples.files) fd.append('example', part(f), f.name);
  const m = await api('/v1/models', { body: fd, method: 'POST' });
  await refreshModels(m.id);
  return m;
}

// -------------------------------------------------------------- exports

function poseObject() {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(Float32Array.from(positions), 3));
  g.setIndex(new THREE.BufferAttribute(Uint32Array.from(triangles), 1));
  g.computeVertexNormals();
  const m = new THREE.Mesh(g, new THREE.MeshStandardMaterial({ color: 0xc9d3e0 }));
  m.name = (state.model && state.model.name || 'meshik') + '-pose-' + state.pose;
  return m;
}

function exportOBJ() {
  if (!positions) throw new MeshikError('no_model', 'open a model first');
  return '# meshik pose ' + state.pose + ' of model ' + (state.model && state.model.id) + '\n' + new OBJExporter().parse(poseObject());
}

function exportGLB() {
  if (!positions) return Promise.reject(new MeshikError('no_model', 'open a model first'));
  return new GLTFExporter().parseAsync(poseObject(), { binary: true });
}

function download(data, name, type) {
  const url = URL.createObjectURL(new Blob([data], { type }));
  const a = document.createElement('a');
  a.href = url; a.download = name;
  document.body.appendChild(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

// ----------------------------------------------------------------- UI

function showError(err) {
  const message = err && err.message ? err.message : String(err);
  const code = err && err.code ? err.code : 'error';
  state.lastError = { code, message };
  $('error-text').textContent = message;
  $('error-code').textContent = code;
  $('error').hidden = false;
  console.warn('meshik:', code, message);
}
function clearError() {
  $('error').hidden = true;
}

function renderStats() {
  const f = (x, d) => (x === null || x === undefined) ? '–' : x.toFixed(d);
  $('stat-solve').textContent = f(state.solveMs, 1);
  $('stat-rtt').textContent = f(state.rttMs, 1);
  $('stat-fps').textContent = f(state.fps, 0);
  $('stat-poses').textContent = f(state.posesPerSec, 0);
  $('stat-pose').textContent = String(state.pose);
  $('stat-iter').textContent = state.iterations === null ? '–'
    : String(state.iterations) + (state.converged === false ? ' (not converged)' : '');
}

function renderWeights() {
  const box = $('weights');
  const w = state.weights || [];
  if (box.children.length !== w.length) {
    box.textContent = '';
    w.forEach((_, i) => {
      const row = document.createElement('div');
      row.className = 'weight';
      row.innerHTML = `<span class="wl">ex ${i}</span><span class="wbar"><span class="wzero"></span><span class="wfill"></span></span><span class="wv"></span>`;
      box.appendChild(row);
    });
  }
  const scale = Math.max(1, ...w.map(Math.abs));
  w.forEach((x, i) => {
    const row = box.children[i], fillEl = row.querySelector('.wfill');
    const frac = Math.abs(x) / scale * 50;
    fillEl.style.left = (x >= 0 ? 50 : 50 - frac) + '%';
    fillEl.style.width = frac + '%';
    fillEl.classList.toggle('neg', x < 0);
    row.querySelector('.wv').textContent = x.toFixed(3);
  });
  $('weights-empty').hidden = w.length > 0;
}

// Region colours: each vertex takes its region's weights as a mix of one
// hue per example (negative weights count as 0). The regions follow the
// handle set, so the labels are fetched again when that set changes.
const exampleHue = (i, n) => new THREE.Color().setHSL(i / Math.max(n, 1), 0.7, 0.5);
let regionFetch = null;
function renderRegions() {
  const W = state.regionWeights, on = $('region-colours').checked && W && positions;
  $('region-colours-row').hidden = !W;
  const key = serverHandles.map(h => h.vertex).sort((a, b) => a - b).join(',');
  if (on && key !== state.regionKey && !regionFetch) {
    regionFetch = api(`/v1/sessions/${encodeURIComponent(state.sessionId)}`, { token: state.token })
      .then(info => { state.regionLabels = info.region_labels || null; state.regionKey = key; })
      .catch(() => {}).finally(() => { regionFetch = null; renderRegions(); });
  }
  const labels = state.regionLabels;
  const use = on && labels && labels.length === positions.length / 3;
  if (use) {
    const n = W[0].length, hues = [...Array(n).keys()].map(i => exampleHue(i, n));
    const col = new Float32Array(positions.length);
    for (let v = 0; v < labels.length; v++) {
      const w = W[labels[v]] || [];
      let r = 0.55, g = 0.58, b = 0.62, sum = 0;
      for (let i = 0; i < n; i++) sum += Math.max(0, w[i] || 0);
      if (sum > 0) {
        r = g = b = 0;
        for (let i = 0; i < n; i++) {
          const a = Math.max(0, w[i] || 0) / sum;
          r += a * hues[i].r; g += a * hues[i].g; b += a * hues[i].b;
        }
      }
      col[3 * v] = r; col[3 * v + 1] = g; col[3 * v + 2] = b;
    }
    geometry.setAttribute('color', new THREE.BufferAttribute(col, 3));
  }
  if (surface.material.vertexColors !== !!use) {
    surface.material.vertexColors = !!use;
    surface.material.color.set(use ? 0xffffff : 0xc9d3e0);
    surface.material.needsUpdate = true;
  }
  redraw();
}

function renderPresence() {
  const ul = $('presence');
  ul.textContent = '';
  for (const c of state.clients.values()) {
    const li = document.createElement('li');
    li.dataset.client = c.id;
    const sw = document.createElement('span');
    sw.className = 'swatch';
    sw.style.background = clientColour(c.id);
    li.appendChild(sw);
    li.appendChild(document.createTextNode(`${c.name || c.id}${c.id === state.clientId ? ' (you)' : ''}`));
    if (performance.now() - (activeAt.get(c.id) || -1e9) < 1500) {
      const act = document.createElement('span');
      act.className = 'posing';
      act.textContent = 'posing';
      li.appendChild(act);
    }
    ul.appendChild(li);
  }
  const st = $('conn');
  st.textContent = state.connected ? 'connected' : retryTimer ? 'reconnecting…' : (state.sessionId ? 'disconnected' : 'no session');
  st.className = state.connected ? 'ok' : 'off';
  $('viewing').hidden = !(state.sessionId && state.role === 'viewer');
  $('role').textContent = state.sessionId && state.role ? state.role : '';
  $('replica').textContent = state.sessionId && state.replica ? 'replica ' + state.replica : '';
}

function renderHandleList() {
  const ul = $('handles');
  ul.textContent = '';
  for (const [v, h] of [...state.handles].sort((a, b) => a[0] - b[0])) {
    const li = document.createElement('li');
    li.className = v === state.selected ? 'sel' : '';
    const owner = state.clients.get(h.owner);
    li.innerHTML = `<span class="swatch" style="background:${clientColour(h.owner)}"></span>`
      + `<span class="hv">v${v}</span><span class="hp">${h.position.map(x => x.toFixed(2)).join(', ')}</span>`
      + `<span class="ho"></span>` + (canEdit() ? `<button class="rm" title="remove handle">×</button>` : '<span></span>');
    li.querySelector('.ho').textContent = h.owner === state.clientId ? 'you'
      : owner ? (owner.name || owner.id) : h.owner ? h.owner + ' (left)' : '';
    li.addEventListener('click', ev => {
      if (ev.target.classList.contains('rm')) { try { removeHandle(v); } catch (e) { showError(e); } }
      else select(v);
    });
    ul.appendChild(li);
  }
  $('handles-empty').hidden = state.handles.size > 0;
  renderButtons();
}

function renderButtons() {
  const live = !!(session && state.connected), edit = live && canEdit();
  $('btn-undo').disabled = !edit || !undoStack.length;
  $('btn-redo').disabled = !edit || !redoStack.length;
  $('btn-remove').disabled = !edit || state.selected === null;
  $('btn-reset').disabled = !edit || !state.handles.size;
  $('btn-obj').disabled = $('btn-glb').disabled = !positions;
  $('btn-open').disabled = !state.models.length;
  const editLink = shareLink('editor'), viewLink = shareLink('viewer');
  $('share-edit').value = editLink;
  $('share-view').value = viewLink;
  $('btn-copy-edit').disabled = !editLink;
  $('btn-copy-view').disabled = !viewLink;
  $('share-note').textContent = !state.sessionId ? ''
    : !editLink && !viewLink ? 'the links come from the page that created the session'
    : !editLink ? 'only the view link is known here'
    : !viewLink ? 'the view link is on the page that created the session' : '';
  $('btn-delete').hidden = !(state.sessionId && state.role === 'owner');
  renderLandingHint();
  $('handles-hint').textContent = canEdit()
    ? 'Click the mesh to pin a vertex; drag the gizmo to pose. Delete removes, Ctrl+Z / Ctrl+Y undo and redo.'
    : 'Watching from a view link: the handles and the pose follow the people editing. Export still works.';
}

// The first gesture, named over the view while the session has fewer than
// two handles (one handle only moves the mesh; two bend it).
function renderLandingHint() {
  const el = $('landing-hint'), n = state.handles.size;
  const show = !!(session && state.connected && canEdit() && positions) && n < 2;
  el.hidden = !show;
  el.textContent = !show ? ''
    : n === 0 ? 'Click the mesh to pin a vertex, then drag its arrows to pose.'
    : 'Drag an arrow to move it; pin a second vertex (the other end) to bend the mesh.';
}

function renderAll() {
  $('model-name').textContent = state.model ? `${state.model.name || state.model.id} (${state.model.id})` : 'no model';
  $('model-info').textContent = state.model
    ? `${state.model.vertices} vertices · ${state.model.triangles} triangles · ${state.model.examples} examples · ${state.mode || ''}`
    : '';
  $('session-id').textContent = state.sessionId || '–';
  renderStats(); renderWeights(); renderPresence(); renderHandleList(); renderButtons();
}

// Buttons run actions; whatever fails is shown in words.
function on(id, ev, fn) {
  $(id).addEventListener(ev, async e => {
    clearError();  // a new action: the last error no longer applies
    try { await fn(e); } catch (err) { showError(err); }
  });
}
on('btn-open', 'click', () => createSession($('model-select').value, $('mode-select').value));
on('btn-refresh', 'click', () => refreshModels($('model-select').value));
on('upload', 'submit', async e => { e.preventDefault(); const m = await uploadModel(e.target); await createSession(m.id, $('mode-select').value); });
on('btn-undo', 'click', () => undo());
on('btn-redo', 'click', () => redo());
on('btn-remove', 'click', () => removeHandle(state.selected));
on('btn-reset', 'click', () => reset());
on('btn-obj', 'click', () => download(exportOBJ(), poseObject().name + '.obj', 'text/plain'));
on('btn-glb', 'click', async () => download(await exportGLB(), poseObject().name + '.glb', 'model/gltf-binary'));
for (const [btn, box, role] of [['btn-copy-edit', 'share-edit', 'editor'], ['btn-copy-view', 'share-view', 'viewer']]) {
  on(btn, 'click', async () => {
    $(box).select();
    try { await navigator.clipboard.writeText(shareLink(role)); } catch (e) { document.execCommand('copy'); }
  });
}
on('btn-delete', 'click', () => deleteSession());
on('btn-frame', 'click', () => frameCamera(false));
$('error-close').addEventListener('click', clearError);
$('wireframe').addEventListener('change', () => { wire.visible = positions !== null && $('wireframe').checked; redraw(); });
$('region-colours').addEventListener('change', () => renderRegions());
// The review tools (review.js): timeline, notes, mirror, animation export.
const review = initReview({
  $, THREE, state, scene, on, showError, download, redraw, myName, canEdit,
  showPositions: p => setPositions(p),
  currentPositions: () => positions,
  boundsRadius: () => (geometry.boundingSphere ? geometry.boundingSphere.radius : 0),
});
$('name').value = (() => { try { return localStorage.getItem('meshik.name'); } catch (e) { return null; } })()
  || 'guest-' + Math.random().toString(36).slice(2, 6);

// ------------------------------------------------------------------ loop

// The frame rate shown is that of this loop: it draws only when something
// changed, so while a pose streams in it is the rate the person sees poses
// drawn at, and when idle the display's own rate.
let frames = 0, lastTick = performance.now();
function loop(now) {
  requestAnimationFrame(loop);
  flushDrag();
  if (renderer && dirty) {
    dirty = false;
    renderer.render(scene, camera);
    // Page load (navigation start) to the first pose drawn, for benchmarks.
    if (state.firstMeshMs === null && state.connected) state.firstMeshMs = performance.now();
  }
  frames++;
  if (now - lastTick >= 1000) {
    state.fps = frames * 1000 / (now - lastTick);
    state.posesPerSec = posesThisSecond * 1000 / (now - lastTick);
    frames = 0; posesThisSecond = 0; lastTick = now;
    renderStats();
    if (state.clients.size > 1) renderPresence();  // who is posing right now
  }
}
requestAnimationFrame(loop);

// --------------------------------------------------------- test hook

// Moves handle v through the points of `path`, one per animation frame, as
// a gizmo drag does (the frame loop streams the latest point), then commits
// the last point as one undoable edit. Resolves when its pose arrives.
async function dragPath(v, path) {
  if (!state.handles.has(v)) throw new MeshikError('bad_vertex', 'vertex ' + v + ' has no handle');
  select(v);
  state.dragging = v;
  dragBefore = state.handles.get(v).position.slice();
  for (const p of path) {
    dragProxy.position.set(p[0], p[1], p[2]);
    transform.dispatchEvent({ type: 'objectChange' });
    await new Promise(r => requestAnimationFrame(r));
  }
  state.dragging = null;
  pendingDrag = null;
  return whenSolved(moveHandle(v, dragBefore, path[path.length - 1]));
}

// Resolves when a solved pose includes our update `seq` (rejects if the
// server refused it).
function whenSolved(seq) {
  if (seq === null || seq === undefined || seq <= ackSeq) return Promise.resolve(state.pose);
  return new Promise((resolve, reject) => {
    waiters.push({ seq, resolve, reject });
    setTimeout(() => reject(new MeshikError('timeout', 'no pose for update ' + seq + ' within 15 s')), 15000);
  });
}

window.meshik = {
  state,
  positions: () => positions ? Array.from(positions) : [],
  restPositions: () => restPositions ? Array.from(restPositions) : [],
  handles: () => [...state.handles].map(([vertex, h]) => ({ vertex, position: h.position.slice(), owner: h.owner })),
  clients: () => [...state.clients.values()],
  addHandle: v => whenSolved(addHandle(v)),
  removeHandle: v => whenSolved(removeHandle(v)),
  // Drags handle v to `target` in `steps` animation frames through the same
  // path as the gizmo (streamed updates, then one undoable edit).
  dragHandle: (v, target, steps = 8) => {
    if (!state.handles.has(v)) return Promise.reject(new MeshikError('bad_vertex', 'vertex ' + v + ' has no handle'));
    const from = state.handles.get(v).position.slice();
    const path = [];
    for (let i = 1; i <= steps; i++) path.push(from.map((x, k) => x + (target[k] - x) * i / steps));
    return dragPath(v, path);
  },
  dragPath: (v, path) => dragPath(v, path),
  undo: () => whenSolved(undo()),
  redo: () => whenSolved(redo()),
  reset: () => whenSolved(reset()),
  select,
  openSession, createSession, shareLink, refreshModels, deleteSession,
  canEdit: () => canEdit(),
  // Sends an update as it is, past the page's own role check (tests: what
  // the page shows when the server refuses). Resolves with the pose that
  // includes it, rejects with the server's error.
  rawUpdate: (set, remove = []) => {
    if (!session || !state.connected) return Promise.reject(new MeshikError('closed', 'not connected to a session'));
    return whenSolved(session.update(set, remove));
  },
  pickAt, project, whenSolved,
  // The per-vertex colours drawn (region colours on), else null.
  vertexColours: () => surface.material.vertexColors && geometry.getAttribute('color')
    ? Array.from(geometry.getAttribute('color').array) : null,
  lastSeq: () => session ? session.seq : 0,
  rttSamples: () => rttSamples.slice(),
  // Client coordinates of the point `worldOffset` away from vertex v's
  // handle along axis k (0 x, 1 y, 2 z): where the gizmo's arrow is.
  projectHandleAxis: (v, k, worldOffset) => {
    const h = state.handles.get(v);
    if (!h) return null;
    const r = canvas.getBoundingClientRect(), p = new THREE.Vector3(...h.position);
    const q = p.clone();
    q.setComponent(k, q.getComponent(k) + worldOffset);
    const a = p.project(camera), b = q.project(camera);
    const toClient = u => ({ x: r.left + (u.x + 1) / 2 * r.width, y: r.top + (1 - u.y) / 2 * r.height });
    return { from: toClient(a), to: toClient(b) };
  },
  // A vertex a real click on the canvas would pick, with its client
  // coordinates, searched on a grid of points near the middle of the view.
  clickTarget: () => {
    const r = canvas.getBoundingClientRect();
    for (let ring = 0; ring < 8; ring++) {
      for (let i = -ring; i <= ring; i++) for (let j = -ring; j <= ring; j++) {
        if (Math.max(Math.abs(i), Math.abs(j)) !== ring) continue;
        const v = pickAt(r.left + r.width * (0.5 + i * 0.04), r.top + r.height * (0.5 + j * 0.04));
        if (v < 0 || state.handles.has(v)) continue;
        const p = project(v);
        if (pickAt(p.x, p.y) === v && markerAt(p.x, p.y) === null) return { vertex: v, x: p.x, y: p.y };
      }
    }
    return null;
  },
  // Drops the WebSocket as a network failure would (the page reconnects).
  dropConnection: () => { if (session) session.ws.close(4000, 'test drop'); },
  exportOBJ,
  review,
  // {bytes, magic} of the .glb the Export button would save.
  exportGLB: async () => {
    const b = new Uint8Array(await exportGLB());
    return { bytes: b.length, magic: String.fromCharCode(...b.slice(0, 4)) };
  },
  ready: false,
};

// ---------------------------------------------------------------- start

async function start() {
  renderAll();
  const models = refreshModels().catch(showError);
  const q = new URLSearchParams(location.hash.slice(1) || location.search.slice(1));
  if (q.get('name')) $('name').value = q.get('name');
  if (q.get('session') && q.get('token')) {
    try { await openSession(q.get('session'), q.get('token')); } catch (err) { showError(err); }
  }
  await models;
  // The landing (no session in the URL): a session on the model the URL
  // names (#model=ID), else on the selected one (the only one, or the first
  // in the list), so the mesh shows at once, ready to click. "New session"
  // still opens another on whichever model is chosen.
  if (!q.get('session') && state.models.length) {
    const wanted = q.get('model'), ids = state.models.map(m => m.id);
    const id = ids.includes(wanted) ? wanted : ids.includes($('model-select').value) ? $('model-select').value : ids[0];
    $('model-select').value = id;
    modelData(id).catch(() => {});  // downloads while the session is made
    try { await createSession(id, $('mode-select').value); } catch (err) { showError(err); }
  }
  // A share link pasted into this tab's address bar changes only the hash.
  window.addEventListener('hashchange', () => {
    const h = new URLSearchParams(location.hash.slice(1));
    if (h.get('name')) $('name').value = h.get('name');
    if (h.get('session') && h.get('token') && (h.get('session') !== state.sessionId || h.get('token') !== state.token)) {
      clearError();
      openSession(h.get('session'), h.get('token')).catch(showError);
    }
  });
  window.meshik.ready = true;
}
start();
