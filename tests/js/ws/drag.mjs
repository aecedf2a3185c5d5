// A dragging client for tests/bench/bench_daemon.py: N updates, one at a
// time (send, wait for "solved" with that seq and its positions frame), on
// an existing session. Prints one JSON line with the round-trip times and
// the server's solve_ms per update.
// Usage: node drag.mjs PORT SESSION TOKEN UPDATES.json   (a JSON array of "set" lists)
import { readFileSync } from 'node:fs';
import WebSocket from 'ws';

const [port, id, token, file] = process.argv.slice(2);
const updates = JSON.parse(readFileSync(file, 'utf8'));
const ws = new WebSocket(`ws://127.0.0.1:${port}/v1/sessions/${id}/ws?token=${token}&name=drag`);
const queue = [];
let waiter = null;
ws.on('message', (data, isBinary) => {
  queue.push(isBinary ? null : JSON.parse(data.toString()));
  if (waiter) { const w = waiter; waiter = null; w(); }
});
const next = async () => {
  while (!queue.length) await new Promise((res) => { waiter = res; });
  return queue.shift();
};
await new Promise((res, rej) => { ws.on('open', res); ws.on('error', rej); });
await next(); await next(); // welcome + positions
const rt = [], solve = [];
for (let i = 0; i < updates.length; i++) {
  const seq = 1000 + i;
  const t0 = process.hrtime.bigint();
  ws.send(JSON.stringify({ type: 'update', seq, set: updates[i] }));
  let m;
  do { m = await next(); } while (!m || m.type !== 'solved' || m.seq !== seq);
  await next();
  rt.push(Number(process.hrtime.bigint() - t0) / 1e6);
  solve.push(m.solve_ms);
}
console.log(JSON.stringify({ rt, solve }));
ws.close(1000);
setTimeout(() => process.exit(0), 50);
