// meshikd interop with Node's `ws` client: one WebSocket round trip on the
// demo model (welcome + positions frame, an update answered by "solved" +
// a float32 frame equal to the HTTP answer for the same handles), then a
// short drag to measure the update round trip. Prints PASS/FAIL lines.
// Usage: node roundtrip.mjs PORT
import WebSocket from 'ws';

const port = Number(process.argv[2]);
const base = `http://127.0.0.1:${port}`;
let failed = 0;
const report = (ok, name, why) => {
  if (ok) console.log(`PASS ${name}`);
  else { failed++; console.log(`FAIL ${name}: ${why}`); }
};

async function json(method, path, body, token) {
  const headers = { 'Content-Type': 'application/json' };
  if (token) headers.Authorization = `Bearer ${token}`;
  const r = await fetch(base + path, { method, headers, body: body ? JSON.stringify(body) : undefined });
  return [r.status, await r.json()];
}

function positions(buf) {
  const dv = new DataView(buf.buffer, buf.byteOffset, buf.byteLength);
  const magic = buf.subarray(0, 4).toString();
  const n = dv.getUint32(12, true);
  const seq = dv.getUint32(8, true);
  const out = new Float64Array(3 * n);
  for (let i = 0; i < 3 * n; i++) out[i] = dv.getFloat32(16 + 4 * i, true);
  return { magic, format: buf[5], seq, n, out };
}

const [, models] = await json('GET', '/v1/models');
const model = models.models[0];
const handles = [
  { vertex: 0, position: [0, 0, 0] },
  { vertex: 480, position: [3, 1, 0] },
];
const [, s1] = await json('POST', '/v1/sessions', { model: model.id });
const [st, httpRes] = await json('PUT', `/v1/sessions/${s1.id}/handles`, { seq: 1, handles }, s1.token);
const [, s2] = await json('POST', '/v1/sessions', { model: model.id });

const ws = new WebSocket(`ws://127.0.0.1:${port}/v1/sessions/${s2.id}/ws?token=${s2.token}&name=node`);
const queue = [];
let waiter = null;
ws.on('message', (data, isBinary) => {
  queue.push(isBinary ? { bin: data } : { json: JSON.parse(data.toString()) });
  if (waiter) { const w = waiter; waiter = null; w(); }
});
const next = async () => {
  while (!queue.length) await new Promise((res) => { waiter = res; });
  return queue.shift();
};
const timer = setTimeout(() => { console.log('FAIL ws_node_roundtrip: timeout'); process.exit(1); }, 20000);
await new Promise((res, rej) => { ws.on('open', res); ws.on('error', rej); });
const welcome = (await next()).json;
const first = positions((await next()).bin);
report(welcome.type === 'welcome' && welcome.clients[0].name === 'node' && first.magic === 'MIKP' &&
       first.n === model.vertices, 'ws_node_welcome', JSON.stringify(welcome).slice(0, 200));
ws.send(JSON.stringify({ type: 'update', seq: 1, set: handles }));
let m;
do { m = await next(); } while (!m.json || m.json.type !== 'solved');
const frame = positions((await next()).bin);
let maxd = 0;
for (let i = 0; i < frame.out.length; i++) maxd = Math.max(maxd, Math.abs(frame.out[i] - httpRes.positions[i]));
report(st === 200 && m.json.seq === 1 && frame.seq === 1 && maxd < 1e-5, 'ws_node_roundtrip',
       `status ${st}, seq ${m.json.seq}, max difference ${maxd}`);

// a drag: update -> solved + frame, one at a time
const rt = [];
const sv = [];
for (let i = 0; i < 100; i++) {
  const t0 = process.hrtime.bigint();
  ws.send(JSON.stringify({ type: 'update', seq: 10 + i, set: [{ vertex: 480, position: [3, 1 + 0.002 * i, 0] }] }));
  do { m = await next(); } while (!m.json || m.json.type !== 'solved' || m.json.seq !== 10 + i);
  sv.push(m.json.solve_ms);
  await next();
  rt.push(Number(process.hrtime.bigint() - t0) / 1e6);
}
rt.sort((a, b) => a - b);
sv.sort((a, b) => a - b);
console.log(`# node ws: update round trip on demo-bar (${model.vertices} vertices): p50 ${rt[50].toFixed(2)} ms, ` +
            `p99 ${rt[98].toFixed(2)} ms; server solve_ms p50 ${sv[50]} p99 ${sv[98]}`);
ws.close(1000, 'done');
await new Promise((res) => ws.on('close', (code) => { report(code === 1000, 'ws_node_close', `code ${code}`); res(); }));
clearTimeout(timer);
process.exit(failed ? 1 : 0);
