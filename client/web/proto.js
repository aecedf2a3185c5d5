// proto.js - the meshik wire protocol as the browser speaks it.
//
// Everything here follows proto/PROTOCOL.md and knows nothing of three.js
// or the DOM, so the page (app.js) only deals in plain arrays and objects:
//   - api(): fetch with the session token, turning every non-2xx answer into
//     a MeshikError that carries the server's own words (error.message);
//   - decodePositions(): the binary "MIKP" positions frame (float32, quant16
//     with its own box or over the session box the welcome announced);
//   - Session: one WebSocket to /v1/sessions/{id}/ws that pairs each text
//     message ("welcome", "solved") with the binary frame that follows it,
//     stamps outgoing updates with a rising seq and measures round trips.

export class MeshikError extends Error {
  constructor(code, message, status) {
    super(message);
    this.code = code;
    this.status = status;
  }
}

// Turns a failed fetch Response into a MeshikError with the server's message
// (or, if the body is not the documented error JSON, the HTTP status text).
async function errorFrom(res) {
  let code = 'http_' + res.status, message = res.status + ' ' + res.statusText;
  try {
    const body = await res.json();
    if (body && body.error) {
      code = body.error.code || code;
      message = body.error.message || message;
    }
  } catch (e) { /* not JSON: keep the status line */ }
  return new MeshikError(code, message, res.status);
}

// fetch() against meshikd. opts: {method, json, body, token, accept}.
// Resolves to the parsed JSON (or null for 204), rejects with MeshikError.
export async function api(path, opts = {}) {
  const headers = {};
  let body = opts.body;
  if (opts.json !== undefined) {
    headers['Content-Type'] = 'application/json';
    body = JSON.stringify(opts.json);
  }
  if (opts.token) headers['Authorization'] = 'Bearer ' + opts.token;
  if (opts.accept) headers['Accept'] = opts.accept;
  let res;
  try {
    res = await fetch(path, { method: opts.method || (body ? 'POST' : 'GET'), headers, body });
  } catch (e) {
    throw new MeshikError('network', 'cannot reach the meshik server (' + e.message + ')', 0);
  }
  if (!res.ok) throw await errorFrom(res);
  // The (empty) body is read all the same: a 204 left unread shows up in
  // (headless) Chromium as an aborted request (net::ERR_ABORTED).
  if (res.status === 204) { await res.arrayBuffer(); return null; }
  if (opts.accept === 'application/octet-stream') return res.arrayBuffer();
  return res.json();
}

export const FRAME_HEADER = 16;
export const FORMAT_FLOAT32 = 0, FORMAT_QUANT16 = 1, FORMAT_DRACO = 2;
// quant16 only: no box in the payload, quantized over the session box and
// delta coded (PROTOCOL.md).
export const FLAG_SESSION_BOX = 1;
const LITTLE_ENDIAN = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;

// The welcome's "quant_box" ({min: [x,y,z], max: [x,y,z]}) as [lo, hi], or
// throws: 3 finite numbers each, min <= max.
function sessionBox(box) {
  const ok = a => Array.isArray(a) && a.length === 3 && a.every(x => typeof x === 'number' && Number.isFinite(x));
  if (!box || !ok(box.min) || !ok(box.max) || [0, 1, 2].some(k => box.min[k] > box.max[k]))
    throw new Error('cannot decode the quant16 frame: the session quant_box is not {min: [x,y,z], max: [x,y,z]} with min <= max');
  return [box.min.map(Math.fround), box.max.map(Math.fround)];
}

// Decodes a binary positions frame. quantBox: the welcome's "quant_box"
// (null if none was announced), used by quant16 frames that carry no box
// of their own. Returns {seq, vertices, positions: Float32Array(vertices*3)}
// or throws an Error saying what is wrong; never reads past the buffer (the
// frame comes from the network).
export function decodePositions(buf, quantBox = null) {
  if (!(buf instanceof ArrayBuffer) || buf.byteLength < FRAME_HEADER)
    throw new Error('positions frame shorter than its header');
  const dv = new DataView(buf);
  const magic = String.fromCharCode(dv.getUint8(0), dv.getUint8(1), dv.getUint8(2), dv.getUint8(3));
  if (magic !== 'MIKP') throw new Error('positions frame has a bad magic');
  const version = dv.getUint8(4), format = dv.getUint8(5);
  if (version !== 1) throw new Error('positions frame version ' + version + ' is not supported');
  const flags = dv.getUint16(6, true), seq = dv.getUint32(8, true), n = dv.getUint32(12, true);
  if (flags !== 0 && !(format === FORMAT_QUANT16 && flags === FLAG_SESSION_BOX))
    throw new Error('positions frame has unknown flags ' + flags);
  // Sizes are checked against the buffer before anything is allocated.
  if (format === FORMAT_FLOAT32) {
    if (buf.byteLength !== FRAME_HEADER + n * 12) throw new Error('float32 positions frame has the wrong size');
    const out = new Float32Array(n * 3);
    if (LITTLE_ENDIAN) out.set(new Float32Array(buf, FRAME_HEADER, n * 3));  // offset 16: aligned
    else for (let i = 0; i < n * 3; i++) out[i] = dv.getFloat32(FRAME_HEADER + 4 * i, true);
    return { seq, vertices: n, positions: out };
  } else if (format === FORMAT_QUANT16 && flags === 0) {
    if (buf.byteLength !== FRAME_HEADER + 24 + n * 6) throw new Error('quant16 positions frame has the wrong size');
    const lo = [0, 1, 2].map(k => dv.getFloat32(FRAME_HEADER + 4 * k, true));
    const hi = [0, 1, 2].map(k => dv.getFloat32(FRAME_HEADER + 12 + 4 * k, true));
    if ([0, 1, 2].some(k => !Number.isFinite(lo[k]) || !Number.isFinite(hi[k]) || lo[k] > hi[k]))
      throw new Error('quant16 positions frame has a bad box');
    const out = new Float32Array(n * 3);
    const base = FRAME_HEADER + 24;
    for (let i = 0; i < n * 3; i++) {
      const k = i % 3;
      out[i] = lo[k] + dv.getUint16(base + 2 * i, true) * (hi[k] - lo[k]) / 65535;
    }
    return { seq, vertices: n, positions: out };
  } else if (format === FORMAT_QUANT16) {
    // Over the session box, delta coded: per coordinate a zigzag LEB128
    // delta (1..3 bytes) from the same axis of the previous vertex.
    const len = buf.byteLength - FRAME_HEADER;
    if (len < 3 * n || len > 9 * n) throw new Error('quant16 positions frame has the wrong size');
    if (!quantBox) throw new Error('quant16 positions frame over the session box, but the welcome announced no quant_box');
    const [lo, hi] = sessionBox(quantBox);
    const step = [0, 1, 2].map(k => (hi[k] - lo[k]) / 65535);
    const bytes = new Uint8Array(buf, FRAME_HEADER), out = new Float32Array(n * 3), prev = [0, 0, 0];
    let at = 0;
    for (let i = 0; i < n * 3; i++) {
      let z = 0, b, shift = 0;
      do {
        if (at === len) throw new Error('quant16 positions frame ends inside a value');
        if (shift === 21) throw new Error('quant16 positions frame has a value longer than 3 bytes');
        b = bytes[at++];
        z += (b & 0x7f) * 2 ** shift;
        shift += 7;
      } while (b & 0x80);
      const k = i % 3, q = prev[k] + (z % 2 ? -(z - 1) / 2 - 1 : z / 2);
      if (q < 0 || q > 65535) throw new Error('quant16 positions frame has a value outside 0..65535');
      prev[k] = q;
      out[i] = lo[k] + q * step[k];
    }
    if (at !== len) throw new Error('quant16 positions frame has ' + (len - at) + ' bytes after its values');
    return { seq, vertices: n, positions: out };
  }
  throw new Error('positions frame format ' + format + ' is not supported by the page');
}

// One client's WebSocket to a session. Callbacks (all optional):
//   onWelcome(msg, positions)  onSolved(msg, positions, rttMs|null)
//   onJoin(client)  onLeave(clientId)  onError(MeshikError, seq)
//   onClose(code, reason)
export class Session {
  constructor({ id, token, name, format = 'float32' }, callbacks) {
    this.id = id;
    this.token = token;
    this.cb = callbacks;
    this.seq = 0;
    this.sentAt = new Map();  // seq -> performance.now() when sent
    this.pending = null;      // text message waiting for its positions frame
    this.quantBox = null;     // the welcome's quant_box (quant16 session box)
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    const q = new URLSearchParams({ token, name, format });
    this.ws = new WebSocket(`${proto}//${location.host}/v1/sessions/${encodeURIComponent(id)}/ws?${q}`);
    this.ws.binaryType = 'arraybuffer';
    this.opened = new Promise((resolve, reject) => {
      this.ws.addEventListener('open', resolve, { once: true });
      this.ws.addEventListener('close', e => reject(new MeshikError('closed', closeText(e.code, e.reason), 0)), { once: true });
    });
    this.ws.addEventListener('message', e => this.receive(e.data));
    this.ws.addEventListener('close', e => this.cb.onClose && this.cb.onClose(e.code, e.reason));
  }

  receive(data) {
    if (typeof data === 'string') {
      let msg;
      try { msg = JSON.parse(data); } catch (e) { return this.fail('bad_message', 'the server sent a message that is not JSON'); }
      switch (msg.type) {
        case 'welcome': this.quantBox = msg.quant_box || null; this.pending = msg; break;
        case 'solved': this.pending = msg; break;
        case 'join': this.cb.onJoin && this.cb.onJoin(msg.client); break;
        case 'leave': this.cb.onLeave && this.cb.onLeave(msg.client); break;
        case 'note': this.cb.onNote && this.cb.onNote(msg.note); break;
        case 'error': {
          const err = msg.error || {};
          this.cb.onError && this.cb.onError(new MeshikError(err.code || 'error', err.message || 'unknown error', 0), msg.seq);
          break;
        }
        default: break;  // pong and future message types
      }
      return;
    }
    let frame;
    try { frame = decodePositions(data, this.quantBox); } catch (e) { return this.fail('bad_frame', e.message); }
    const msg = this.pending;
    this.pending = null;
    if (!msg) return;
    if (msg.type === 'welcome') {
      this.clientId = msg.client;
      this.cb.onWelcome && this.cb.onWelcome(msg, frame.positions);
    } else {
      // msg.seq is our latest seq that this pose includes: its round trip.
      let rtt = null;
      if (msg.seq && this.sentAt.has(msg.seq)) {
        rtt = performance.now() - this.sentAt.get(msg.seq);
        for (const s of this.sentAt.keys()) if (s <= msg.seq) this.sentAt.delete(s);
      }
      this.cb.onSolved && this.cb.onSolved(msg, frame.positions, rtt);
    }
  }

  fail(code, message) {
    this.cb.onError && this.cb.onError(new MeshikError(code, message, 0), 0);
  }

  // Sends {"type": "update"} (set: [{vertex, position}], remove: [vertex]);
  // returns its seq.
  update(set, remove) {
    const msg = { type: 'update', seq: ++this.seq, set: set || [], remove: remove || [] };
    return this.send(msg);
  }

  replace(handles) {
    return this.send({ type: 'replace', seq: ++this.seq, handles });
  }

  send(msg) {
    if (this.ws.readyState !== WebSocket.OPEN) throw new MeshikError('closed', 'not connected to the session', 0);
    this.sentAt.set(msg.seq, performance.now());
    this.ws.send(JSON.stringify(msg));
    return msg.seq;
  }

  close() {
    this.closing = true;
    this.ws.close(1000);
  }
}

export function closeText(code, reason) {
  const why = {
    1001: 'the server is going away or the session was deleted',
    1002: 'protocol error', 1003: 'unsupported data', 1006: 'the connection was lost',
    1007: 'invalid message', 1008: 'access refused (wrong session token?)',
    1009: 'message too big', 1011: 'server error',
  }[code] || 'closed (code ' + code + ')';
  return reason ? why + ': ' + reason : why;
}
