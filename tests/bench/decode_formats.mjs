// decode_formats.mjs OUT_DIR MESH... - the Node half of tests/bench/bench_formats.sh.
//
// For each MESH, reads OUT_DIR/MESH.meta.json and the frames written by
// build/bench_formats (one per format), decodes each the way a JavaScript
// client would, and times the median over the meta's repetition count
// (after 3 warm-up decodes):
//   json     JSON.parse of the answer text (already a string, as a
//            WebSocket text message or fetch().text() gives it), .positions;
//   float32  MIKP header check + a Float32Array view over the payload;
//   quant16  MIKP header check + dequantization into a new Float32Array,
//            x = min + q * (max - min) / 65535 per axis (PROTOCOL.md), over
//            the session box (meta "quant_box", as the welcome announces
//            it) for a frame with flag 1 (its q delta coded: zigzag
//            LEB128), else over the frame's own box (plain uint16);
//   dracoB   MIKP header check + the npm draco3d WASM decoder
//            (DecodeBufferToMesh, POSITION as float32 via
//            GetAttributeDataArrayForAllPoints, as three.js's DRACOLoader).
// Each decoded frame is compared with OUT_DIR/MESH.positions.f64 (the
// solver's doubles): the max error per format, and whether every
// coordinate is within the format's bound (meta "bound", per axis; float32
// also per value: |d - x| <= 2^-24 |x|; quant16 adds, for a coordinate
// outside its box, the distance by which it is out, since it is clamped).
// Prints one table per mesh and the issue's two summary lines, writes
// OUT_DIR/formats.json. Exit status 1 if a bound is exceeded or a decode
// fails.
import { readFileSync, writeFileSync } from 'node:fs';
import { createRequire } from 'node:module';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';
import { performance } from 'node:perf_hooks';

const here = dirname(fileURLToPath(import.meta.url));
const jsDir = join(here, '..', 'js');
const require = createRequire(join(jsDir, 'package.json'));
const draco3d = require('draco3d');
const dracoVersion = JSON.parse(readFileSync(join(jsDir, 'node_modules', 'draco3d', 'package.json'), 'utf8')).version;

const [outDir, ...meshes] = process.argv.slice(2);
if (!outDir || meshes.length === 0) {
  console.error('usage: node decode_formats.mjs OUT_DIR MESH...');
  process.exit(2);
}
const dm = await draco3d.createDecoderModule({});

// A fresh ArrayBuffer holding exactly the file, as a WebSocket binary message.
function readArrayBuffer(path) {
  const b = readFileSync(path);
  const ab = new ArrayBuffer(b.byteLength);
  new Uint8Array(ab).set(b);
  return ab;
}

// The MIKP header: returns { format, flags, n } or throws. Flag 1 (no box
// in the payload, the session box) is valid on quant16 only.
function header(ab, wantFormat) {
  const dv = new DataView(ab);
  if (ab.byteLength < 16) throw new Error('frame shorter than its header');
  if (dv.getUint32(0, false) !== 0x4d494b50) throw new Error('bad magic');
  if (dv.getUint8(4) !== 1) throw new Error('bad version');
  const format = dv.getUint8(5);
  if (format !== wantFormat) throw new Error(`format ${format}, expected ${wantFormat}`);
  const flags = dv.getUint16(6, true);
  if (flags !== 0 && !(format === 1 && flags === 1)) throw new Error('bad flags');
  return { format, flags, n: dv.getUint32(12, true) };
}

function decodeFloat32(ab) {
  const { n } = header(ab, 0);
  if (ab.byteLength !== 16 + 12 * n) throw new Error('float32 frame length');
  return new Float32Array(ab, 16, 3 * n);
}

// The 6 floats (min xyz, max xyz) a quant16 frame is quantized over.
function quant16Box(ab, sessionBox) {
  const { flags } = header(ab, 1);
  if (flags === 0) return new Float32Array(ab, 16, 6);
  if (!sessionBox) throw new Error('quant16 frame over the session box, and no quant_box');
  return Float32Array.from([...sessionBox.min, ...sessionBox.max]);
}

function decodeQuant16(ab, sessionBox) {
  const { flags, n } = header(ab, 1);
  if (flags === 1) return decodeQuant16Delta(ab, n, quant16Box(ab, sessionBox));
  if (ab.byteLength !== 40 + 6 * n) throw new Error('quant16 frame length');
  const box = quant16Box(ab, sessionBox);
  const min0 = box[0], min1 = box[1], min2 = box[2];
  const s0 = (box[3] - min0) / 65535, s1 = (box[4] - min1) / 65535, s2 = (box[5] - min2) / 65535;
  const q = new Uint16Array(ab, 40, 3 * n);
  const out = new Float32Array(3 * n);
  for (let i = 0; i < 3 * n; i += 3) {
    out[i] = min0 + q[i] * s0;
    out[i + 1] = min1 + q[i + 1] * s1;
    out[i + 2] = min2 + q[i + 2] * s2;
  }
  return out;
}

// The session-box payload: per coordinate a zigzag LEB128 delta (1..3
// bytes) from the same axis of the previous vertex, all bytes consumed.
function decodeQuant16Delta(ab, n, box) {
  const len = ab.byteLength - 16;
  if (len < 3 * n || len > 9 * n) throw new Error('quant16 frame length');
  const p = new Uint8Array(ab, 16), out = new Float32Array(3 * n);
  const lo = [box[0], box[1], box[2]], s = [0, 1, 2].map((k) => (box[3 + k] - box[k]) / 65535);
  let at = 0, q0 = 0, q1 = 0, q2 = 0;
  const next = () => {
    let b = p[at++], z = b & 0x7f;
    if (b & 0x80) {
      b = p[at++]; z |= (b & 0x7f) << 7;
      if (b & 0x80) { b = p[at++]; z |= b << 14; if (b & 0x80) throw new Error('quant16 value longer than 3 bytes'); }
    }
    if (at > len) throw new Error('quant16 frame ends inside a value');
    return z & 1 ? -(z >>> 1) - 1 : z >>> 1;
  };
  for (let i = 0; i < 3 * n; i += 3) {
    q0 += next(); q1 += next(); q2 += next();
    if ((q0 | q1 | q2) < 0 || q0 > 65535 || q1 > 65535 || q2 > 65535) throw new Error('quant16 value out of range');
    out[i] = lo[0] + q0 * s[0];
    out[i + 1] = lo[1] + q1 * s[1];
    out[i + 2] = lo[2] + q2 * s[2];
  }
  if (at !== len) throw new Error('quant16 frame has bytes after its values');
  return out;
}

function decodeDraco(ab) {
  const { n } = header(ab, 2);
  const bytes = new Int8Array(ab, 16);
  const decoder = new dm.Decoder();
  const buffer = new dm.DecoderBuffer();
  buffer.Init(bytes, bytes.byteLength);
  // meshikd sends a point cloud (point i = vertex i); a mesh is accepted too
  const isMesh = decoder.GetEncodedGeometryType(buffer) === dm.TRIANGULAR_MESH;
  const mesh = isMesh ? new dm.Mesh() : new dm.PointCloud();
  try {
    const status = isMesh ? decoder.DecodeBufferToMesh(buffer, mesh) : decoder.DecodeBufferToPointCloud(buffer, mesh);
    if (!status.ok()) throw new Error(status.error_msg());
    if (mesh.num_points() !== n) throw new Error(`${mesh.num_points()} points, header says ${n}`);
    const att = decoder.GetAttribute(mesh, decoder.GetAttributeId(mesh, dm.POSITION));
    const size = 3 * n * 4;
    const ptr = dm._malloc(size);
    try {
      if (!decoder.GetAttributeDataArrayForAllPoints(mesh, att, dm.DT_FLOAT32, size, ptr))
        throw new Error('GetAttributeDataArrayForAllPoints failed');
      return new Float32Array(dm.HEAPF32.buffer, ptr, 3 * n).slice();
    } finally {
      dm._free(ptr);
    }
  } finally {
    dm.destroy(mesh); dm.destroy(buffer); dm.destroy(decoder);
  }
}

function median(v) {
  const s = [...v].sort((a, b) => a - b), k = s.length >> 1;
  return s.length % 2 ? s[k] : 0.5 * (s[k - 1] + s[k]);
}

const pad = (s, w) => String(s).padStart(w);
const padEnd = (s, w) => String(s).padEnd(w);
const sci = (x) => (x === 0 ? '0' : x.toExponential(2));

let failures = 0;
const results = [];
for (const mesh of meshes) {
  const meta = JSON.parse(readFileSync(join(outDir, `${mesh}.meta.json`), 'utf8'));
  const f64 = readFileSync(join(outDir, `${mesh}.positions.f64`));
  const ref = new Float64Array(f64.buffer.slice(f64.byteOffset, f64.byteOffset + f64.byteLength));
  if (ref.length !== 3 * meta.vertices) throw new Error(`${mesh}: positions.f64 has ${ref.length / 3} vertices`);
  const float32Bytes = meta.formats.find((f) => f.name === 'float32').bytes;
  const rows = [];
  for (const f of meta.formats) {
    const path = join(outDir, f.file);
    let input, decode;
    if (f.name === 'json') {
      input = readFileSync(path, 'utf8');
      decode = (s) => JSON.parse(s).positions;
    } else {
      input = readArrayBuffer(path);
      decode = f.name === 'float32' ? decodeFloat32 : f.name === 'quant16' ? (ab) => decodeQuant16(ab, meta.quant_box)
        : decodeDraco;
    }
    const row = { ...f, decode_ms: null, max_error: null, within_bound: false, error: null };
    try {
      let out = decode(input);
      for (let r = 0; r < 2; r++) decode(input);
      const times = [];
      for (let r = 0; r < meta.reps; r++) {
        const t0 = performance.now();
        out = decode(input);
        times.push(performance.now() - t0);
      }
      row.decode_ms = median(times);
      if (out.length !== ref.length) throw new Error(`decoded ${out.length / 3} vertices, expected ${meta.vertices}`);
      // quant16 would clamp coordinates outside its box (the encoder picks
      // the session box only if the pose is inside it): their bound would
      // grow by the distance out; counted, expected 0.
      const box = f.name === 'quant16' ? quant16Box(input, meta.quant_box) : null;
      let maxErr = 0, bad = 0, firstBad = -1, outside = 0;
      for (let i = 0; i < ref.length; i++) {
        const e = Math.abs(out[i] - ref[i]);
        let bound = f.bound[i % 3];
        if (box) {
          const out = Math.max(box[i % 3] - ref[i], ref[i] - box[3 + i % 3], 0);
          if (out > 0) outside++;
          bound += out;
        }
        if (!(e <= bound) || (f.name === 'float32' && !(e <= 2 ** -24 * Math.abs(ref[i])))) {
          bad++;
          if (firstBad < 0) firstBad = i;
        }
        if (!(e <= maxErr)) maxErr = e; // NaN propagates
      }
      row.max_error = maxErr;
      row.within_bound = bad === 0;
      if (box) row.coordinates_outside_box = outside;
      if (bad) {
        row.error = `${bad} coordinates beyond the bound (first: vertex ${Math.floor(firstBad / 3)} axis ${firstBad % 3})`;
        failures++;
      }
    } catch (e) {
      row.error = String(e.message || e);
      failures++;
    }
    rows.push(row);
  }
  results.push({ ...meta, formats: rows });

  console.log();
  console.log(`${mesh}: ${meta.vertices} vertices, ${meta.triangles} triangles; the frame is a solved pose ` +
    `(${meta.examples} examples, ${meta.handles} handles at poses/02.obj, ${meta.frame_solve.iterations} iterations); ` +
    `medians of ${meta.reps} (encode: C, decode: Node ${process.version}, draco3d ${dracoVersion} WASM)`);
  console.log(`${padEnd('format', 8)} | ${pad('bytes/frame', 11)} | ${pad('vs float32', 10)} | ${pad('encode ms', 9)} ${pad('(cpu)', 8)} | ` +
    `${pad('Node decode ms', 14)} | max error (bound)`);
  for (const r of rows) {
    const err = r.max_error === null ? 'n/a' : `${sci(r.max_error)} (${sci(Math.max(...r.bound))})`;
    console.log(`${padEnd(r.name, 8)} | ${pad(r.bytes, 11)} | ${pad((r.bytes / float32Bytes).toFixed(4), 10)} | ` +
      `${pad(r.encode_ms.toFixed(3), 9)} ${pad(`(${r.encode_cpu_ms.toFixed(3)})`, 8)} | ${pad(r.decode_ms === null ? 'n/a' : r.decode_ms.toFixed(3), 14)} | ${err}` +
      (r.error ? `  FAILED: ${r.error}` : ''));
  }
  console.log(`solver drag frame on ${mesh}: ${meta.drag_frame_ms.toFixed(1)} ms (cpu ${meta.drag_frame_cpu_ms.toFixed(1)} ms; median of ${meta.drag_frames} warm-started solves, ` +
    `${meta.drag_iterations} iterations)` + (meta.vertices_outside_box ? `; ${meta.vertices_outside_box} vertices beyond the model's box` : ''));
  const qb = meta.quant_box, q16 = rows.find((r) => r.name === 'quant16');
  console.log(`quant16 on ${mesh}: ${meta.quant16_layout === 'session_box' ? 'no box in the frame, over the session box' : 'the frame\'s own box (the pose leaves the session box)'} ` +
    `[${qb.min.map((x) => x.toPrecision(6)).join(', ')}] .. [${qb.max.map((x) => x.toPrecision(6)).join(', ')}] ` +
    `(model bounds + 25% of the largest extent; ${meta.coordinates_outside_quant_box} coordinates outside it, ` +
    `${q16.coordinates_outside_box ?? '?'} outside the box used); bound per axis ${q16.bound.map(sci).join(' / ')}`);
}

console.log();
const horse = results.find((r) => r.mesh === 'horse');
if (horse) {
  const q = horse.formats.find((f) => f.name === 'quant16'), f = horse.formats.find((f) => f.name === 'float32');
  const ratio = q.bytes / f.bytes;
  console.log(`quant16 / float32 on horse: ${ratio.toFixed(4)} (target <= 0.5)` +
    (ratio <= 0.5 ? `: met (${q.bytes} of ${f.bytes} bytes, ${horse.quant16_layout === 'session_box' ? 'no box in the frame' : 'with its own box'})`
      : `: NOT met, over by ${q.bytes - f.bytes / 2} bytes (${horse.quant16_layout === 'session_box' ? 'no box in the frame' : 'the frame carries its own 24-byte box: the pose leaves the session box'})`));
}
for (const r of results) {
  if (r.mesh === 'horse') continue;
  const q = r.formats.find((f) => f.name === 'quant16'), f = r.formats.find((f) => f.name === 'float32');
  console.log(`quant16 / float32 on ${r.mesh}: ${(q.bytes / f.bytes).toFixed(4)} (${r.quant16_layout === 'session_box' ? 'no box in the frame' : 'with its own box'})`);
}
for (const r of results) {
  const d = r.formats.find((f) => f.name === 'draco14');
  const limits = d.encode_ms >= r.drag_frame_ms || d.encode_cpu_ms >= r.drag_frame_cpu_ms;
  console.log(`Draco 14-bit encode / solve frame: ${d.encode_ms.toFixed(2)} ms / ${r.drag_frame_ms.toFixed(1)} ms (${r.mesh}; ` +
    `cpu ${d.encode_cpu_ms.toFixed(2)} / ${r.drag_frame_cpu_ms.toFixed(1)} ms): ` +
    (limits ? 'encoding LIMITS the frame rate' :
      `encoding is ${(100 * d.encode_cpu_ms / r.drag_frame_cpu_ms).toFixed(1)}% of the solve's cpu time, not the limit`));
}
writeFileSync(join(outDir, 'formats.json'), JSON.stringify({
  node: process.version, draco3d: dracoVersion, date: new Date().toISOString(), meshes: results,
}, null, 1) + '\n');
if (failures) console.log(`decode_formats: ${failures} format(s) failed the decode or the error bound`);
process.exit(failures ? 1 : 0);
