// review.js - the page's review tools (issue 12): a timeline over the
// session's history, notes pinned on the mesh, the mirror toggle and the
// animation export. app.js owns the view and the session; this module gets
// what it needs through the context object given to initReview, and app.js
// calls its hooks (afterPositions, onPose, onNote, viewingPast/hold,
// mirrorEdit/mirrorSet, onSession).
//   - Timeline: a scrubber over poses first..current. Scrubbing shows the
//     past pose (GET .../poses/{n}, float32) without changing the session;
//     live poses arriving meanwhile are held and shown on "live". An editor
//     gets "restore", which POSTs .../restore: a new pose with pose n's
//     handles (the timeline then follows it, live).
//   - Notes: listed (GET .../notes, then each WebSocket "note"), pinned on
//     their vertex as small markers on the pose shown; a click on a note
//     (list or timeline tick) jumps to its pose. Every role may add one.
//   - Mirror: the server's map (GET /v1/models/{id}/mirror), so that every
//     client agrees; with the toggle on, an edit of vertex v also sets (or
//     removes) map[v] at the target reflected across the plane.
import { api, MeshikError } from './proto.js';

export function initReview(ctx) {
  const { $, THREE, state } = ctx;
  const r = {
    first: 0,           // first pose the history keeps
    keep: 0,            // without --data-dir: how many poses it keeps
    shown: null,        // pose shown from the history, or null (live)
    held: null,         // the latest live positions while a past pose is shown
    notes: [],
    mirror: null,       // the server's mirror answer for this model
    mirrorOn: false,
    loading: 0,
  };
  const pins = new THREE.Group();
  ctx.scene.add(pins);
  const pinGeometry = new THREE.OctahedronGeometry(1, 0);
  const pinMaterial = new THREE.MeshStandardMaterial({ color: 0xffd84a, emissive: 0x886600, roughness: 0.5 });

  const sid = () => encodeURIComponent(state.sessionId);
  const auth = () => ({ token: state.token });

  // ------------------------------------------------------------ timeline

  function renderTimeline() {
    const sc = $('scrubber');
    const last = state.pose;
    // (in memory mode the server keeps only the last `keep` poses)
    const lo = Math.max(1, r.first || 1, r.keep ? last - r.keep + 1 : 1);
    sc.min = String(lo);
    sc.max = String(Math.max(lo, last));
    sc.disabled = !state.sessionId || last < 1;
    if (r.shown === null) sc.value = String(last);
    $('timeline-pose').textContent = !state.sessionId ? '–'
      : r.shown === null ? `pose ${last} (live)` : `pose ${r.shown} of ${last}`;
    $('btn-live').disabled = r.shown === null;
    $('btn-restore').hidden = !ctx.canEdit();
    $('btn-restore').disabled = r.shown === null || !ctx.canEdit();
    $('timeline').classList.toggle('past', r.shown !== null);
    const ticks = $('timeline-ticks');
    ticks.textContent = '';
    const span = Math.max(1, Number(sc.max) - lo);
    for (const n of r.notes) {
      if (n.pose < lo) continue;
      const t = document.createElement('button');
      t.className = 'tick';
      t.title = `note ${n.id} on pose ${n.pose}: ${n.text}`;
      t.style.left = (100 * (n.pose - lo) / span) + '%';
      t.addEventListener('click', () => showPose(n.pose).catch(ctx.showError));
      ticks.appendChild(t);
    }
  }

  // Shows pose n (a past one) without touching the session.
  async function showPose(n) {
    n = Math.round(Number(n));
    if (!state.sessionId) throw new MeshikError('closed', 'no session');
    if (n >= state.pose && r.held === null) return goLive();
    const res = await fetch(`/v1/sessions/${sid()}/poses/${n}`, {
      headers: { Accept: 'application/octet-stream', Authorization: 'Bearer ' + state.token } });
    if (!res.ok) {
      let e = {};
      try { e = (await res.json()).error || {}; } catch (x) { /* not JSON */ }
      throw new MeshikError(e.code || 'error', e.message || `pose ${n}: HTTP ${res.status}`, res.status);
    }
    const p = new Float32Array(await res.arrayBuffer());
    if (r.shown === null) r.held = Float32Array.from(ctx.currentPositions() || []);
    r.shown = n;
    ctx.showPositions(p);
    renderTimeline();
    return n;
  }

  function goLive() {
    if (r.held) ctx.showPositions(r.held);
    r.held = null;
    r.shown = null;
    renderTimeline();
    return state.pose;
  }

  async function restore() {
    if (r.shown === null) throw new MeshikError('bad_request', 'scrub to a past pose first');
    const n = r.shown;
    const res = await fetch(`/v1/sessions/${sid()}/restore`, {
      method: 'POST', body: JSON.stringify({ pose: n }),
      headers: { 'Content-Type': 'application/json', Authorization: 'Bearer ' + state.token } });
    const j = await res.json().catch(() => ({}));
    if (!res.ok) {
      const e = j.error || {};
      throw new MeshikError(e.code || 'error', e.message || 'restore failed', res.status);
    }
    r.held = null;
    r.shown = null;
    renderTimeline();
    return j.pose;
  }

  // ---------------------------------------------------------------- notes

  function pinRadius() {
    const s = ctx.boundsRadius();
    return s > 0 ? 0.02 * s : 0.02;
  }

  function drawPins(pos) {
    pins.clear();
    if (!pos) return;
    const rad = pinRadius();
    for (const n of r.notes) {
      if (n.vertex === null || n.vertex === undefined || 3 * n.vertex + 2 >= pos.length) continue;
      const m = new THREE.Mesh(pinGeometry, pinMaterial);
      m.position.set(pos[3 * n.vertex], pos[3 * n.vertex + 1], pos[3 * n.vertex + 2]);
      m.scale.setScalar(rad);
      m.userData.note = n.id;
      pins.add(m);
    }
    ctx.redraw();
  }

  function renderNotes() {
    const ul = $('notes');
    ul.textContent = '';
    for (const n of r.notes) {
      const li = document.createElement('li');
      li.dataset.note = String(n.id);
      const head = document.createElement('span');
      head.className = 'nh';
      head.textContent = `pose ${n.pose}${n.vertex !== null && n.vertex !== undefined ? ' · v' + n.vertex : ''} · ${n.author}`;
      const body = document.createElement('span');
      body.className = 'nt';
      body.textContent = n.text;
      li.append(head, body);
      li.addEventListener('click', () => showPose(n.pose).catch(ctx.showError));
      ul.appendChild(li);
    }
    $('notes-empty').hidden = r.notes.length > 0;
    $('btn-note').disabled = !state.sessionId;
    drawPins(ctx.currentPositions());
    renderTimeline();
  }

  function addNoteLocal(n) {
    if (!n || r.notes.some(x => x.id === n.id)) return;
    r.notes.push(n);
    r.notes.sort((a, b) => a.id - b.id);
    renderNotes();
  }

  async function loadNotes() {
    const out = [];
    let from = 1;
    while (from !== null && from !== undefined) {
      const j = await api(`/v1/sessions/${sid()}/notes?from=${from}&limit=1000`, auth());
      out.push(...j.notes);
      from = j.next;
    }
    r.notes = out;
    renderNotes();
  }

  // A note on the pose shown, at the selected handle's vertex if any.
  async function addNote(text, vertex) {
    if (!state.sessionId) throw new MeshikError('closed', 'no session');
    const pose = r.shown !== null ? r.shown : state.pose;
    const body = { pose, text, author: ctx.myName() };
    if (vertex !== null && vertex !== undefined) body.vertex = vertex;
    const n = await api(`/v1/sessions/${sid()}/notes`, { json: body, token: state.token });
    addNoteLocal(n);
    return n;
  }

  // --------------------------------------------------------------- mirror

  async function loadMirror() {
    r.mirror = null;
    if (!state.model) return null;
    r.mirror = await api(`/v1/models/${encodeURIComponent(state.model.id)}/mirror`);
    const m = r.mirror;
    $('mirror-info').textContent = `${m.matched} of ${m.vertices} vertices have a mirror`
      + (m.vertices - m.matched ? ` (${m.vertices - m.matched} without: not mirrored)` : '');
    return m;
  }

  function reflect(p) {
    const { point: c, normal: n } = r.mirror.plane;
    const t = (p[0] - c[0]) * n[0] + (p[1] - c[1]) * n[1] + (p[2] - c[2]) * n[2];
    return [p[0] - 2 * t * n[0], p[1] - 2 * t * n[1], p[2] - 2 * t * n[2]];
  }

  function mirrorOf(v) {
    if (!r.mirrorOn || !r.mirror) return -1;
    const m = r.mirror.map[v];
    return m === undefined || m < 0 || m === v ? -1 : m;
  }

  // An edit [{vertex, before, after}] with each vertex's mirror added.
  function mirrorEdit(edit) {
    if (!r.mirrorOn || !r.mirror) return edit;
    const out = edit.slice();
    const has = new Set(edit.map(c => c.vertex));
    for (const c of edit) {
      const m = mirrorOf(c.vertex);
      if (m < 0 || has.has(m)) continue;
      const h = state.handles.get(m);
      out.push({ vertex: m, before: h ? h.position.slice() : null, after: c.after ? reflect(c.after) : null });
      has.add(m);
    }
    return out;
  }

  // A streamed drag's set [{vertex, position}] with the mirrors added.
  function mirrorSet(set) {
    if (!r.mirrorOn || !r.mirror) return set;
    const out = set.slice();
    for (const s of set) {
      const m = mirrorOf(s.vertex);
      if (m >= 0 && !out.some(x => x.vertex === m)) out.push({ vertex: m, position: reflect(s.position) });
    }
    return out;
  }

  async function setMirror(on) {
    if (on && !r.mirror) await loadMirror();
    r.mirrorOn = !!on;
    $('mirror').checked = r.mirrorOn;
    return r.mirrorOn;
  }

  // --------------------------------------------------------------- export

  async function exportAnimation(query = '') {
    const res = await fetch(`/v1/sessions/${sid()}/export.glb${query}`, { headers: { Authorization: 'Bearer ' + state.token } });
    if (!res.ok) {
      let e = {};
      try { e = (await res.json()).error || {}; } catch (x) { /* not JSON */ }
      throw new MeshikError(e.code || 'error', e.message || 'export failed', res.status);
    }
    return res.arrayBuffer();
  }

  // ---------------------------------------------------------------- hooks

  async function onSession() {
    r.shown = null;
    r.held = null;
    r.notes = [];
    r.mirror = null;
    r.first = 1;
    renderNotes();
    if (!state.sessionId) return;
    const [h, info] = await Promise.all([api(`/v1/sessions/${sid()}/history?limit=1`, auth()),
      api(`/v1/sessions/${sid()}`, auth())]);
    r.first = h.first || 1;
    r.keep = info.history && info.history.storage === 'memory' ? info.history.keep : 0;
    await loadNotes();
    if (r.mirrorOn) await loadMirror();
  }

  $('scrubber').addEventListener('input', e => {
    const n = Number(e.target.value);
    (n >= state.pose ? Promise.resolve(goLive()) : showPose(n)).catch(ctx.showError);
  });
  ctx.on('btn-live', 'click', () => goLive());
  ctx.on('btn-restore', 'click', () => restore());
  ctx.on('note-form', 'submit', async e => {
    e.preventDefault();
    const text = $('note-text').value.trim();
    if (!text) throw new MeshikError('bad_request', 'write the note first');
    await addNote(text, state.selected);
    $('note-text').value = '';
  });
  ctx.on('mirror', 'change', e => setMirror(e.target.checked));
  ctx.on('btn-anim', 'click', async () => {
    const b = await exportAnimation();
    ctx.download(b, `${state.sessionId}-history.glb`, 'model/gltf-binary');
  });

  return {
    // app.js hooks
    onSession: () => onSession().catch(ctx.showError),
    onPose: () => renderTimeline(),
    onNote: n => addNoteLocal(n),
    viewingPast: () => r.shown !== null,
    hold: p => { r.held = Float32Array.from(p); },
    afterPositions: p => drawPins(p),
    mirrorEdit, mirrorSet,
    // actions (also for tests)
    showPose, goLive, restore, addNote, setMirror, loadMirror, exportAnimation,
    reflect: p => reflect(p),
    info: () => ({ first: r.first, shown: r.shown, notes: r.notes.slice(), mirrorOn: r.mirrorOn, pins: pins.children.length,
      mirror: r.mirror ? { plane: r.mirror.plane, matched: r.mirror.matched } : null }),
    mirrorMap: () => (r.mirror ? r.mirror.map.slice() : null),
  };
}
