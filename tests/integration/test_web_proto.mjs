// test_web_proto.mjs - the browser page's protocol decoder (client/web/proto.js)
// on its own, in node: positions frames as PROTOCOL.md lays them out
// (float32 and quant16, with the quant16 error bound), and hostile frames
// (short, bad magic, bad version, wrong size, unknown format) refused with an
// Error rather than read past the buffer. No browser, no daemon.
import path from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';

const ROOT = process.env.MESHIK_ROOT || path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const { decodePositions, FRAME_HEADER } = await import(pathToFileURL(path.join(ROOT, 'client/web/proto.js')).href);

let failures = 0;
const check = (n, ok, why) => { if (ok) console.log(`PASS web_proto_${n}`); else { failures++; console.log(`FAIL web_proto_${n}: ${why}`); } };

// A frame as the server writes it: header, then the payload bytes.
function frame({ magic = 'MIKP', version = 1, format = 0, seq = 0, n = 0, payload = new Uint8Array(0) }) {
  const buf = new ArrayBuffer(FRAME_HEADER + payload.byteLength);
  const dv = new DataView(buf);
  for (let i = 0; i < 4; i++) dv.setUint8(i, magic.charCodeAt(i));
  dv.setUint8(4, version); dv.setUint8(5, format); dv.setUint16(6, 0, true);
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
refuses('format', frame({ format: 9, n: 1, payload: new Uint8Array(12) }));

process.exit(failures ? 1 : 0);
