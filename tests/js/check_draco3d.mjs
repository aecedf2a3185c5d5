// check_draco3d.mjs DIR - the JavaScript half of tests/integration/test_draco_js.sh.
//
// 1. Decodes every buffer listed in DIR/expected.json (written by meshik's
//    shim through tests/js/mdraco_export.c) with the npm draco3d decoder and
//    checks vertex count, order, faces, point ids and the error bound.
// 2. Encodes the same deterministic grid (gridPoint, as in mdraco_export.c)
//    and handle set with draco3d's encoder into DIR/js_*.drc, which the C
//    side then decodes with the shim ("mdraco_export check").
// Prints PASS/FAIL lines; decode times in Node as "#" lines.
import { readFileSync, writeFileSync } from 'node:fs';
import { performance } from 'node:perf_hooks';
import draco3d from 'draco3d';

const dir = process.argv[2];
let failures = 0;
const report = (name, ok, why) => {
  if (ok) console.log(`PASS ${name}`);
  else { console.log(`FAIL ${name}: ${why}`); failures++; }
};

const NX = 23, NY = 13, N = NX * NY, NF = 2 * (NX - 1) * (NY - 1), NH = 40;
const P = new Float32Array(3 * N), T = new Uint32Array(3 * NF), IDS = new Int32Array(N);
for (let j = 0; j < NY; j++) for (let i = 0; i < NX; i++) {
  const v = j * NX + i;
  P[3 * v] = i * 0.05; P[3 * v + 1] = j * 0.07; P[3 * v + 2] = 0.2 * Math.sin(0.5 * i) * Math.cos(0.3 * j);
  IDS[v] = v;
}
for (let j = 0, f = 0; j < NY - 1; j++) for (let i = 0; i < NX - 1; i++, f += 2) {
  const a = j * NX + i, b = a + 1, c = a + NX, d = c + 1;
  T.set([a, b, d, a, d, c], 3 * f);
}
const HP = new Float32Array(3 * NH), HID = new Int32Array(NH);
for (let k = 0; k < NH; k++) {
  HID[k] = (k * 37 + 5) % N;
  for (let c = 0; c < 3; c++) HP[3 * k + c] = P[3 * HID[k] + c] + 0.01 * k;
}

function decode(dm, bytes) {
  const decoder = new dm.Decoder();
  const buffer = new dm.DecoderBuffer();
  buffer.Init(new Int8Array(bytes.buffer, bytes.byteOffset, bytes.byteLength), bytes.byteLength);
  const type = decoder.GetEncodedGeometryType(buffer);
  let geom, status;
  if (type === dm.TRIANGULAR_MESH) { geom = new dm.Mesh(); status = decoder.DecodeBufferToMesh(buffer, geom); }
  else if (type === dm.POINT_CLOUD) { geom = new dm.PointCloud(); status = decoder.DecodeBufferToPointCloud(buffer, geom); }
  else { dm.destroy(buffer); dm.destroy(decoder); throw new Error(`geometry type ${type}`); }
  try {
    if (!status.ok()) throw new Error(status.error_msg());
    const n = geom.num_points();
    const att = decoder.GetAttribute(geom, decoder.GetAttributeId(geom, dm.POSITION));
    const fa = new dm.DracoFloat32Array();
    decoder.GetAttributeFloatForAllPoints(geom, att, fa);
    const positions = new Float32Array(3 * n);
    for (let i = 0; i < 3 * n; i++) positions[i] = fa.GetValue(i);
    dm.destroy(fa);
    let faces = null;
    if (type === dm.TRIANGULAR_MESH) {
      const nf = geom.num_faces();
      faces = new Uint32Array(3 * nf);
      const ia = new dm.DracoInt32Array();
      for (let f = 0; f < nf; f++) {
        decoder.GetFaceFromMesh(geom, f, ia);
        for (let k = 0; k < 3; k++) faces[3 * f + k] = ia.GetValue(k);
      }
      dm.destroy(ia);
    }
    let ids = null;
    const idAtt = decoder.GetAttributeIdByMetadataEntry(geom, 'name', 'point_id');
    if (idAtt >= 0) {
      const ia = new dm.DracoInt32Array();
      decoder.GetAttributeInt32ForAllPoints(geom, decoder.GetAttribute(geom, idAtt), ia);
      ids = new Int32Array(n);
      for (let i = 0; i < n; i++) ids[i] = ia.GetValue(i);
      dm.destroy(ia);
    }
    return { mesh: type === dm.TRIANGULAR_MESH, n, positions, faces, ids };
  } finally {
    dm.destroy(geom); dm.destroy(buffer); dm.destroy(decoder);
  }
}

const maxErr = (a, ai, b, bi) => Math.max(...[0, 1, 2].map((c) => Math.abs(a[3 * ai + c] - b[3 * bi + c])));

const dm = await draco3d.createDecoderModule({});
const expected = JSON.parse(readFileSync(`${dir}/expected.json`, 'utf8'));
for (const e of expected) {
  const name = `draco3d_decodes_${e.file.replace('.drc', '')}`;
  const bytes = readFileSync(`${dir}/${e.file}`);
  let g;
  const t0 = performance.now();
  try { g = decode(dm, bytes); } catch (err) { report(name, false, `decode: ${err.message}`); continue; }
  const ms = performance.now() - t0;
  const n = e.positions.length / 3;
  const why = [];
  if (g.n !== n) why.push(`${g.n} points, expected ${n}`);
  if (e.kind.startsWith('mesh') !== g.mesh) why.push(`mesh ${g.mesh}, expected kind ${e.kind}`);
  let worst = 0;
  if (!why.length) {
    if (e.kind === 'mesh_eb_ids') { // renumbered: the ids say where each point belongs
      if (!g.ids) why.push('no point_id attribute found by metadata');
      else {
        const seen = new Uint8Array(n);
        for (let i = 0; i < n; i++) { seen[g.ids[i]] = 1; worst = Math.max(worst, maxErr(g.positions, i, e.positions, g.ids[i])); }
        if (seen.some((s) => !s)) why.push('ids do not cover every vertex');
      }
    } else { // same order
      for (let i = 0; i < n; i++) worst = Math.max(worst, maxErr(g.positions, i, e.positions, i));
      if (e.kind === 'mesh_seq' && (g.faces.length !== e.triangles.length || g.faces.some((v, i) => v !== e.triangles[i])))
        why.push('faces differ from the input (order or content)');
      if (e.kind === 'points_ids' && (!g.ids || g.ids.some((v, i) => v !== e.ids[i]))) why.push('point ids differ');
    }
    if (worst > e.bound) why.push(`max error ${worst} over the bound ${e.bound}`);
  }
  report(name, why.length === 0, why.join('; '));
  console.log(`# draco3d decode ${e.file}: ${bytes.length} bytes, ${ms.toFixed(2)} ms, max error ${worst.toExponential(3)} (bound ${e.bound.toExponential(3)})`);
}

// draco3d's encoder -> files for the shim.
const em = await draco3d.createEncoderModule({});
function encodeToFile(file, build, isMesh, method) {
  const encoder = new em.Encoder();
  const out = new em.DracoInt8Array();
  const { geom, builder } = build();
  encoder.SetAttributeQuantization(em.POSITION, 14);
  if (method !== undefined) encoder.SetEncodingMethod(method);
  const len = isMesh ? encoder.EncodeMeshToDracoBuffer(geom, out) : encoder.EncodePointCloudToDracoBuffer(geom, false, out);
  const bytes = new Uint8Array(len);
  for (let i = 0; i < len; i++) bytes[i] = out.GetValue(i) & 0xff;
  writeFileSync(`${dir}/${file}`, bytes);
  em.destroy(out); em.destroy(geom); em.destroy(builder); em.destroy(encoder);
  return len;
}
function withIdMetadata(builder, geom, attId) {
  const mb = new em.MetadataBuilder();
  const md = new em.Metadata();
  mb.AddStringEntry(md, 'name', 'point_id');
  builder.SetMetadataForAttribute(geom, attId, md);
  em.destroy(mb);
}
const handles = (meta) => () => {
  const builder = new em.PointCloudBuilder();
  const geom = new em.PointCloud();
  builder.AddFloatAttribute(geom, em.POSITION, NH, 3, HP);
  const idAtt = builder.AddInt32Attribute(geom, em.GENERIC, NH, 1, HID);
  if (meta) withIdMetadata(builder, geom, idAtt);
  return { geom, builder };
};
const mesh = (ids) => () => {
  const builder = new em.MeshBuilder();
  const geom = new em.Mesh();
  builder.AddFacesToMesh(geom, NF, T);
  builder.AddFloatAttributeToMesh(geom, em.POSITION, N, 3, P);
  if (ids) withIdMetadata(builder, geom, builder.AddInt32Attribute(geom, em.GENERIC, N, 1, IDS));
  return { geom, builder };
};
// A mesh with two vertices at one position (1 and 3): draco3d's encoder
// merges points with identical attribute values unless ids keep them apart.
const DP = new Float32Array([0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 0, 0, 1, 1, 0]);
const DT = new Uint32Array([0, 1, 2, 3, 4, 2]);
const dupMesh = (ids) => () => {
  const builder = new em.MeshBuilder();
  const geom = new em.Mesh();
  builder.AddFacesToMesh(geom, 2, DT);
  builder.AddFloatAttributeToMesh(geom, em.POSITION, 5, 3, DP);
  if (ids) withIdMetadata(builder, geom, builder.AddInt32Attribute(geom, em.GENERIC, 5, 1, new Int32Array([0, 1, 2, 3, 4])));
  return { geom, builder };
};
try {
  const sizes = [
    encodeToFile('js_dup_noids.drc', dupMesh(false), true, em.MESH_SEQUENTIAL_ENCODING),
    encodeToFile('js_dup_ids.drc', dupMesh(true), true, em.MESH_SEQUENTIAL_ENCODING),
    encodeToFile('js_handles_ids_meta.drc', handles(true), false),
    encodeToFile('js_handles_ids_nometa.drc', handles(false), false),
    encodeToFile('js_mesh_seq.drc', mesh(false), true, em.MESH_SEQUENTIAL_ENCODING),
    encodeToFile('js_mesh_eb_ids.drc', mesh(true), true, em.MESH_EDGEBREAKER_ENCODING),
  ];
  report('draco3d_encoder_writes_buffers', sizes.every((s) => s > 0), `sizes ${sizes.join(', ')}`);
} catch (err) {
  report('draco3d_encoder_writes_buffers', false, err.message);
}
process.exit(failures ? 1 : 0);
