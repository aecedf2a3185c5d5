// test_web_proto.mjs - the browser page's protocol decoder (client/web/proto.js)
// on its own, in node: positions frames as PROTOCOL.md lays them out
// (float32 and quant16, with the quant16 error bound, both with its own box
// and over the welcome's session box "quant_box"), and hostile frames
// (short, bad magic, bad version, wrong size, unknown format or flags, a
// boxless frame without a session box) refused with an Error rather than
// read past the buffer. Roles: the Session hands a server "error" with code
// "forbidden" (a viewer's update) to the page as that code, the server's
// words and the update's seq, and the welcome's "role" and "replica" reach
// the page as sent; api() turns a 403 answer into a MeshikError with the
// server's code and message, and a 204 into null. No browser, no daemon
// (fetch is a stand-in returning real Response objects).
import path from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';

const ROOT = process.env.MESHIK_ROOT || path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const { decodePositions, FRAME_HEADER, FLAG_SESSION_BOX } = await import(pathToFileURL(path.join(ROOT, 'client/web/proto.js')).href);

let failures = 0;
const check = (n, ok, why) => { if (ok) console.log(`PASS web_proto_${n}`); else { failures++; console.log(`FAIL web_proto_${n}: ${why}`); } };

// A frame as the server writes it: header, then the payload bytes.
function frame({ magic = 'MIKP', version = 1, format = 0, flags = 0, seq = 0, n = 0, payload = new Uint8Array(0) }) {
  const buf = new ArrayBuffer(FRAME_HEADER + payload.byteLength);
  const dv = new DataView(buf);
  for (let i = 0; i < 4; i++) dv.setUint8(i, magic.charCodeAt(i));
  dv.setUint8(4, version); dv.setUint8(5, format); dv.setUint16(6, flags, true);
  dv.setUint32(8, seq, true); dv.setUint32(12, n, true);
  new Uint8Array(buf, FRAME_HEADER).set(payload);
  return buf;
}

// Deterministic test positions (a small LCG, no Math.random).
let state = 12345;
const rnd = () => ((state = (state * 1103515245 + 12345) >>> 0) / 2 ** 32) * 20 - 10;
const n = 257;
const pos = Float32Array.from({ length: n * 3 }, rnd);

{
  const payload = new Uint8Array(n * 12);
  const dv = new DataView(payload.buffer);
  pos.forEach((x, i) => dv.setFloat32(4 * i, x, true));
  const f = decodePositions(frame({ format: 0, seq: 77, n, payload }));
  let same = f.positions.length === n * 3;
  for (let i = 0; same && i < n * 3; i++) same = f.positions[i] === pos[i];
  check('float32', f.seq === 77 && f.vertices === n && same, `seq ${f.seq}, vertices ${f.vertices}, values equal: ${same}`);
}

{
  const lo = [0, 1, 2].map(k => Math.min(...pos.filter((_, i) => i % 3 === k)));
  const hi = [0, 1, 2].map(k => Math.max(...pos.filter((_, i) => i % 3 === k)));
  const payload = new Uint8Array(24 + n * 6);
  const dv = new DataView(payload.buffer);
  [...lo, ...hi].forEach((x, k) => dv.setFloat32(4 * k, x, true));
  const lof = [0, 1, 2].map(k => dv.getFloat32(4 * k, true)), hif = [0, 1, 2].map(k => dv.getFloat32(12 + 4 * k, true));
  pos.forEach((x, i) => {
    const k = i % 3;
    dv.setUint16(24 + 2 * i, Math.round((x - lof[k]) / (hif[k] - lof[k]) * 65535), true);
  });
  const f = decodePositions(frame({ format: 1, seq: 3, n, payload }));
  // PROTOCOL.md: error bound (max - min) / 131070 per axis (plus float32
  // rounding of the decoded value).
  let worst = 0;
  for (let i = 0; i < n * 3; i++) {
    const k = i % 3, bound = (hif[k] - lof[k]) / 131070 + 4 * 2 ** -24 * 10;
    worst = Math.max(worst, Math.abs(f.positions[i] - pos[i]) / bound);
  }
  check('quant16', f.seq === 3 && f.vertices === n && worst <= 1, `worst error is ${worst.toFixed(3)} of the bound`);
}

// The boxless layout: flags FLAG_SESSION_BOX, no box, the uint16 q over the
// session box of the welcome (as the daemon writes it: the model's bounds
// grown by 25% of the largest extent, float32 corners), delta coded: per
// coordinate zigzag(q - q of that axis at the previous vertex) as LEB128.
const quantBox = { min: [-15, -15.5, -14.25], max: [15, 14.75, 15.125] };
function leb128(z) {
  const out = [];
  do { out.push((z & 0x7f) | (z >= 0x80 ? 0x80 : 0)); z >>>= 7; } while (z);
  return out;
}
function sessionPayload(box) {
  const bytes = [], prev = [0, 0, 0];
  pos.forEach((x, i) => {
    const k = i % 3, q = Math.round((x - box.min[k]) / (box.max[k] - box.min[k]) * 65535), d = q - prev[k];
    prev[k] = q;
    bytes.push(...leb128(d >= 0 ? 2 * d : -2 * d - 1));
  });
  return Uint8Array.from(bytes);
}
{
  const payload = sessionPayload(quantBox);
  const f = decodePositions(frame({ format: 1, flags: FLAG_SESSION_BOX, seq: 4, n, payload }), quantBox);
  let worst = 0;
  for (let i = 0; i < n * 3; i++) {
    const k = i % 3, bound = (quantBox.max[k] - quantBox.min[k]) / 131070 + 4 * 2 ** -24 * 15;
    worst = Math.max(worst, Math.abs(f.positions[i] - pos[i]) / bound);
  }
  check('quant16_session_box', f.seq === 4 && f.vertices === n && payload.byteLength > 3 * n && worst <= 1 && worst > 0.5,
    `worst error is ${worst.toFixed(3)} of the bound`);
  // the Session object takes quant_box from its welcome and decodes with it
  const { Session } = await import(pathToFileURL(path.join(ROOT, 'client/web/proto.js')).href);
  const got = [];
  const fake = Object.create(Session.prototype);
  Object.assign(fake, { cb: { onWelcome: (m, p) => got.push(p), onError: e => got.push(e) }, pending: null, quantBox: null, sentAt: new Map() });
  fake.receive(JSON.stringify({ type: 'welcome', client: 'c1', quant_box: quantBox }));
  fake.receive(frame({ format: 1, flags: FLAG_SESSION_BOX, seq: 0, n, payload }));
  check('session_uses_welcome_quant_box', got.length === 1 && got[0] instanceof Float32Array && got[0][5] === f.positions[5],
    `got ${got.map(String).join(', ').slice(0, 200)}`);
}

const refuses = (name, buf) => {
  let msg = null;
  try { decodePositions(buf); } catch (e) { msg = e.message; }
  // The decoder's own words, not an allocation failure or a RangeError.
  check('refuses_' + name, msg !== null && /frame/.test(msg), msg === null ? 'decoded a bad frame without an error' : 'failed with: ' + msg);
};
refuses('short', new ArrayBuffer(FRAME_HEADER - 1));
refuses('not_a_buffer', 'MIKP');
refuses('magic', frame({ magic: 'MIKQ', n: 1, payload: new Uint8Array(12) }));
refuses('version', frame({ version: 2, n: 1, payload: new Uint8Array(12) }));
refuses('float32_truncated', frame({ n: 2, payload: new Uint8Array(12) }));
refuses('float32_trailing', frame({ n: 1, payload: new Uint8Array(16) }));
refuses('huge_count', frame({ n: 0xffffffff, payload: new Uint8Array(12) }));
refuses('quant16_truncated', frame({ format: 1, n: 2, payload: new Uint8Array(24 + 6) }));
refuses('quant16_session_without_box', frame({ format: 1, flags: FLAG_SESSION_BOX, n: 1, payload: new Uint8Array(6) }));
{
  let msg = null;
  try { decodePositions(frame({ format: 1, flags: FLAG_SESSION_BOX, n: 1, payload: new Uint8Array(6) })); } catch (e) { msg = e.message; }
  check('quant16_session_without_box_says_why', msg !== null && /quant_box/.test(msg), String(msg));
}
refuses('quant16_session_sized_as_boxed', frame({ format: 1, flags: FLAG_SESSION_BOX, n: 1, payload: new Uint8Array(24 + 6) }));
refuses('quant16_boxed_sized_as_session', frame({ format: 1, flags: 0, n: 4, payload: new Uint8Array(24) }));
// hand-made delta payloads (n = 1: three values)
const session = (bytes, count = 1) => frame({ format: 1, flags: FLAG_SESSION_BOX, n: count, payload: Uint8Array.from(bytes) });
{
  // x: q = 65535, then 65534 (zigzag 1 = -1); y: 0, then 1 (zigzag 2); z: 0, 0
  const f = decodePositions(session([0xfe, 0xff, 0x07, 0x00, 0x00, 0x01, 0x02, 0x00], 2), quantBox);
  check('quant16_session_hand_made', f.positions[0] === Math.fround(15) && f.positions[1] === Math.fround(-15.5) &&
    f.positions[3] === Math.fround(-15 + 65534 * (30 / 65535)) && f.positions[4] === Math.fround(-15.5 + 30.25 / 65535) &&
    f.positions[5] === Math.fround(-14.25), `decoded ${Array.from(f.positions)}`);
}
const refusesWithBox = (name, buf) => {
  let msg = null;
  try { decodePositions(buf, quantBox); } catch (e) { msg = e.message; }
  check('refuses_' + name, msg !== null && /frame/.test(msg), msg === null ? 'decoded a bad frame without an error' : 'failed with: ' + msg);
};
refusesWithBox('delta_below_zero', session([0x01, 0x00, 0x00]));
refusesWithBox('delta_above_65535', session([0x80, 0x80, 0x08, 0x00, 0x00]));
refusesWithBox('delta_overlong', session([0x80, 0x80, 0x80, 0x00, 0x00, 0x00]));
refusesWithBox('delta_past_end', session([0x00, 0x00, 0x00, 0x00, 0x00, 0x81], 2));
refusesWithBox('delta_trailing', session([0x00, 0x00, 0x00, 0x00]));
refusesWithBox('delta_too_short_for_count', session([0, 0, 0, 0, 0, 0, 0, 0, 0], 4));
refusesWithBox('delta_huge_count', session([0, 0, 0, 0, 0, 0, 0, 0, 0], 0xffffffff));
refuses('unknown_flags', frame({ format: 1, flags: 2, n: 1, payload: new Uint8Array(24 + 6) }));
refuses('session_flag_on_float32', frame({ format: 0, flags: FLAG_SESSION_BOX, n: 1, payload: new Uint8Array(12) }));
{
  const bad = [{ min: [1, 0, 0], max: [0, 1, 1] }, { min: [0, 0], max: [1, 1, 1] }, { min: [0, NaN, 0], max: [1, 1, 1] }, { max: [1, 1, 1] }];
  let all = true;
  for (const box of bad) {
    let msg = null;
    try { decodePositions(frame({ format: 1, flags: FLAG_SESSION_BOX, n: 1, payload: new Uint8Array(6) }), box); } catch (e) { msg = e.message; }
    all = all && msg !== null && /quant_box/.test(msg);
  }
  check('refuses_bad_session_box', all, 'a malformed quant_box was used');
}
{
  const b = new Uint8Array(24 + 6);
  new DataView(b.buffer).setFloat32(0, NaN, true);
  refuses('quant16_nan_box', frame({ format: 1, n: 1, payload: b }));
}
refuses('format', frame({ format: 9, n: 1, payload: new Uint8Array(12) }));

// ---- roles: forbidden errors and the welcome's role/replica ----
{
  const { Session, api, MeshikError } = await import(pathToFileURL(path.join(ROOT, 'client/web/proto.js')).href);
  const seen = [];
  const fake = Object.create(Session.prototype);
  Object.assign(fake, { cb: { onWelcome: m => seen.push(['welcome', m]), onError: (e, seq) => seen.push(['error', e, seq]) },
    pending: null, quantBox: null, sentAt: new Map() });
  fake.receive(JSON.stringify({ type: 'welcome', client: 'c7', role: 'viewer', replica: 'east-1', pose: 0 }));
  fake.receive(frame({ format: 0, n: 1, payload: new Uint8Array(12) }));
  const words = 'a viewer token can watch but not move handles';
  fake.receive(JSON.stringify({ type: 'error', seq: 5, error: { code: 'forbidden', message: words } }));
  const w = seen.find(x => x[0] === 'welcome'), e = seen.find(x => x[0] === 'error');
  check('welcome_role_replica', w && w[1].role === 'viewer' && w[1].replica === 'east-1' && w[1].client === 'c7',
    JSON.stringify(seen.map(x => [x[0], x[1] && x[1].role, x[1] && x[1].replica])));
  check('ws_forbidden_error', e && e[1] instanceof MeshikError && e[1].code === 'forbidden' && e[1].message === words && e[2] === 5,
    e ? `code ${e[1].code}, message ${e[1].message}, seq ${e[2]}` : 'no error passed on');

  const realFetch = globalThis.fetch;
  const calls = [];
  globalThis.fetch = async (url, opts) => {
    calls.push([url, opts.method, opts.headers.Authorization]);
    if (opts.method === 'DELETE' && opts.headers.Authorization === 'Bearer ed')
      return new Response(JSON.stringify({ error: { code: 'forbidden', message: 'needs the owner token' } }),
        { status: 403, headers: { 'Content-Type': 'application/json' } });
    return new Response(null, { status: 204 });
  };
  let refused = null, deleted;
  try {
    try { await api('/v1/sessions/s0123456789abcdef', { method: 'DELETE', token: 'ed' }); } catch (err) { refused = err; }
    deleted = await api('/v1/sessions/s0123456789abcdef', { method: 'DELETE', token: 'own' });
  } finally {
    globalThis.fetch = realFetch;
  }
  check('api_forbidden', refused instanceof MeshikError && refused.code === 'forbidden' && refused.status === 403 &&
    refused.message === 'needs the owner token' && calls[0][2] === 'Bearer ed',
    refused ? `${refused.code} ${refused.status} ${refused.message}` : 'the 403 was not an error');
  check('api_204_is_null', deleted === null && calls.length === 2 && calls[1][1] === 'DELETE', `got ${JSON.stringify(deleted)}`);
}

process.exit(failures ? 1 : 0);
