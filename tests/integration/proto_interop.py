#!/usr/bin/python3
"""proto_interop.py - proto/mws.c against an independent RFC 6455
implementation, Python's websockets library (python3-websockets).

Builds tests/integration/proto_interop/mws_driver.c (a command-line face of
mws.c) and checks, in both directions and both roles:
  - Sec-WebSocket-Accept for random keys equals websockets' accept_key;
  - frames serialized by websockets (masked and unmasked, every length
    form, fragmented messages with pings between fragments, close frames)
    parse in mws to the same messages, fed in random chunks;
  - frames built by mws parse in websockets to the same frames, and close
    frames to the same code and reason;
  - frames websockets can produce but RFC 6455 forbids here (RSV bits
    without an extension, invalid UTF-8 text, wrong masking) are rejected
    by mws with the close code websockets itself would use;
  - over loopback sockets: the C client handshake (mws_client_request,
    mws_client_check_response) against a websockets server, and the C
    server handshake (mws_check_upgrade, mws_accept_key) against a
    websockets client, each followed by frames both ways and a close.
Prints PASS/FAIL/SKIP lines; takes a few seconds.
"""
import base64
import os
import random
import subprocess
import sys

ROOT = os.environ.get("MESHIK_ROOT") or os.path.abspath(os.path.join(os.path.dirname(__file__), "../.."))
BUILD = os.environ.get("MESHIK_BUILD") or os.path.join(ROOT, "build")
failures = 0


def report(ok, name, why=""):
    global failures
    if ok:
        print("PASS " + name)
    else:
        failures += 1
        print("FAIL %s: %s" % (name, why))
    sys.stdout.flush()


try:
    from websockets.frames import Frame, Opcode, Close
    from websockets.streams import StreamReader
    from websockets.utils import accept_key
except Exception as e:  # pragma: no cover
    # only the package's absence is a skip; installed but not importing as read here is a failure
    if isinstance(e, ModuleNotFoundError) and e.name == "websockets":
        print("SKIP interop.ws: python3-websockets is not installed")
        sys.exit(0)
    print("FAIL interop.ws: python3-websockets is installed but does not import as expected: %r" % e)
    sys.exit(1)

out_dir = os.path.join(BUILD, "interop")
os.makedirs(out_dir, exist_ok=True)
driver = os.path.join(out_dir, "mws_driver")
cc = subprocess.run(["cc", "-std=c11", "-D_GNU_SOURCE", "-O1", "-g", "-Wall", "-Wextra", "-Werror",
                     "-I" + os.path.join(ROOT, "proto"),
                     os.path.join(ROOT, "tests/integration/proto_interop/mws_driver.c"),
                     os.path.join(ROOT, "proto/mws.c"), "-o", driver, "-lnettle"],
                    capture_output=True, text=True)
if cc.returncode != 0:
    report(False, "interop.ws.build", cc.stderr[:400])
    sys.exit(1)

rng = random.Random(6455)


def run(args, data):
    p = subprocess.run([driver] + args, input=data, capture_output=True, timeout=60)
    if p.returncode != 0:
        raise RuntimeError("driver %s exited %d: %s" % (args, p.returncode, p.stderr[:200]))
    return p.stdout


def mws_parse(data, role, max_size=1 << 24, seed=1):
    """Events [(opcode, payload, close_code)] and the final status ("END" or "ERROR n")."""
    lines = run(["parse", role, str(max_size), str(seed)], data).decode().splitlines()
    events = []
    for ln in lines[:-1]:
        op, hx, code = ln.split(" ")
        events.append((int(op), b"" if hx == "-" else bytes.fromhex(hx), int(code)))
    return events, lines[-1] if lines else "(nothing)"


def ws_parse_all(data, mask):
    """Frames parsed by websockets from data."""
    reader = StreamReader()
    reader.feed_data(data)
    reader.feed_eof()
    frames = []
    while reader.buffer:
        gen = Frame.parse(reader.read_exact, mask=mask, max_size=None, extensions=[])
        try:
            while True:
                next(gen)
        except StopIteration as stop:
            frames.append(stop.value)
    return frames


# 1. accept keys
bad = [k for k in (base64.b64encode(rng.randbytes(16)).decode() for _ in range(50))
       if run(["accept", k], b"").decode().strip() != accept_key(k)]
bad += [k for k in ["dGhlIHNhbXBsZSBub25jZQ=="] if run(["accept", k], b"").decode().strip() != accept_key(k)]
report(not bad, "interop.ws.accept_key", "differs for %s" % bad[:3])

# 2. websockets -> mws
SIZES = [0, 1, 2, 125, 126, 127, 1000, 65535, 65536, 70000]


def random_text(n):
    """Valid UTF-8 of about n bytes: code points from every length class."""
    classes = [(0x20, 0x7f), (0x80, 0x800), (0x800, 0xd800), (0xe000, 0x10000), (0x10000, 0x110000)]
    out = []
    size = 0
    while size < n:
        lo, hi = classes[rng.randrange(5)]
        ch = chr(rng.randrange(lo, hi))
        out.append(ch)
        size += len(ch.encode())
    return "".join(out).encode()


def message_stream(mask):
    """Random messages as websockets frames; returns (bytes, expected events)."""
    wire = []
    expect = []
    for _ in range(40):
        text = rng.random() < 0.5
        n = rng.choice(SIZES)
        data = random_text(n) if text else rng.randbytes(n)
        op = Opcode.TEXT if text else Opcode.BINARY
        if rng.random() < 0.4 and len(data) > 1:
            cuts = sorted(rng.sample(range(1, len(data)), min(3, len(data) - 1)))  # may split UTF-8 sequences
            pieces = [data[a:b] for a, b in zip([0] + cuts, cuts + [len(data)])]
            for i, piece in enumerate(pieces):
                fop = op if i == 0 else Opcode.CONT
                wire.append(Frame(fop, piece, fin=(i == len(pieces) - 1)).serialize(mask=mask))
                if i < len(pieces) - 1 and rng.random() < 0.5:  # between fragments
                    pl = bytes(rng.getrandbits(8) for _ in range(rng.choice([0, 5, 125])))
                    wire.append(Frame(Opcode.PING, pl).serialize(mask=mask))
                    expect.append((9, pl, 0))
        else:
            wire.append(Frame(op, data).serialize(mask=mask))
        expect.append((1 if text else 2, data, 0))
    reason = random_text(40)[:40]
    while True:  # cut at a character boundary
        try:
            reason.decode()
            break
        except UnicodeDecodeError:
            reason = reason[:-1]
    wire.append(Frame(Opcode.CLOSE, Close(4000, reason.decode()).serialize()).serialize(mask=mask))
    expect.append((8, (4000).to_bytes(2, "big") + reason, 4000))
    return b"".join(wire), expect


for role, mask in (("server", True), ("client", False)):
    ok, why = True, ""
    for trial in range(6):
        wire, expect = message_stream(mask)
        events, status = mws_parse(wire, role, seed=trial + 1)
        if status != "END" or events != expect:
            ok = False
            first = next((i for i, (a, b) in enumerate(zip(events, expect)) if a != b), min(len(events), len(expect)))
            why = "trial %d: status %s, %d events vs %d expected, first difference at %d: %r vs %r" % (
                trial, status, len(events), len(expect), first,
                (events[first][0], len(events[first][1]), events[first][2]) if first < len(events) else None,
                (expect[first][0], len(expect[first][1]), expect[first][2]) if first < len(expect) else None)
            break
    report(ok, "interop.ws.websockets_to_mws.%s" % role, why)

# 3. mws -> websockets
for mask in (True, False):
    spec, expect = [], []
    for _ in range(60):
        op = rng.choice([1, 2, 2, 9, 10])
        n = rng.choice([0, 1, 125] if op >= 9 else SIZES)
        data = random_text(n) if op == 1 else rng.randbytes(n)
        m = rng.randbytes(4).hex() if mask else "-"
        spec.append("%d %s %s" % (op, data.hex() or "-", m))
        expect.append((op, data))
    for code, reason in ((1000, ""), (1001, "going away"), (3001, "\u00e9" * 70), (0, "")):
        m = rng.randbytes(4).hex() if mask else "-"
        spec.append("close %d %s %s" % (code, reason.encode().hex() or "-", m))
        body = Close(code, reason[:61] if code == 3001 else reason).serialize() if code else b""
        expect.append((8, body))
    wire = run(["build"], ("\n".join(spec) + "\n").encode())
    try:
        frames = ws_parse_all(wire, mask)
        got = [(int(f.opcode), f.data) for f in frames]
        fins = all(f.fin for f in frames)
        closes = [Close.parse(f.data) for f in frames if f.opcode == Opcode.CLOSE and f.data]
        ok = got == expect and fins and [c.code for c in closes] == [1000, 1001, 3001]
        why = "%d frames vs %d; first difference at %s" % (
            len(got), len(expect), next((i for i, (a, b) in enumerate(zip(got, expect)) if a != b), "-"))
    except Exception as e:
        ok, why = False, "websockets rejected the frames: %r" % e
    report(ok, "interop.ws.mws_to_websockets.%s" % ("masked" if mask else "unmasked"), why)

# 4. frames websockets can write that must be refused, with the close code
#    websockets itself uses when it parses them (1002 protocol, 1007 data)
cases = [
    ("rsv1", Frame(Opcode.TEXT, b"a", rsv1=True), True, "server", 1002),
    ("rsv3", Frame(Opcode.BINARY, b"a", rsv3=True), False, "client", 1002),
    ("invalid_utf8", Frame(Opcode.TEXT, b"\xed\xa0\x80"), True, "server", 1007),
    ("unmasked_to_server", Frame(Opcode.TEXT, b"a"), False, "server", 1002),
    ("masked_to_client", Frame(Opcode.TEXT, b"a"), True, "client", 1002),
    ("orphan_continuation", Frame(Opcode.CONT, b"a"), True, "server", 1002),
]
for name, frame, mask, role, code in cases:
    rsv = (0x40 if frame.rsv1 else 0) | (0x10 if frame.rsv3 else 0)
    frame.rsv1 = frame.rsv3 = False  # websockets refuses to write RSV bits: set them after
    wire = bytearray(frame.serialize(mask=mask))
    wire[0] |= rsv
    events, status = mws_parse(bytes(wire), role)
    report(status == "ERROR %d" % code and not events, "interop.ws.rejects.%s" % name, "got %s" % status)

# the size cap against a websockets-built 70000-byte message
events, status = mws_parse(Frame(Opcode.BINARY, bytes(70000)).serialize(mask=True), "server", max_size=65536)
report(status == "ERROR 1009" and not events, "interop.ws.rejects.over_cap", "got %s" % status)

# 5. handshakes over loopback sockets: the C client side (mws_client_request,
#    mws_client_check_response) against a websockets server, and the C
#    server side (mws_check_upgrade, mws_accept_key) against a websockets
#    client (which offers permessage-deflate, as browsers do; it is declined
#    by not answering it).
import asyncio
import websockets


async def read_frames(reader, role, want):
    """Reads until `want` events parse from the bytes received (10 s max)."""
    data = b""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + 10
    while True:
        events, status = mws_parse(data, role)
        if len(events) >= want or status != "END" or loop.time() > deadline:
            return events, status
        try:
            chunk = await asyncio.wait_for(reader.read(65536), max(0.1, deadline - loop.time()))
        except asyncio.TimeoutError:
            continue
        if not chunk:
            return events, status
        data += chunk


async def c_client_vs_websockets_server():
    async def echo(ws, path=None):
        async for msg in ws:
            await ws.send(msg)

    async with websockets.serve(echo, "127.0.0.1", 0, compression=None) as server:
        port = server.sockets[0].getsockname()[1]
        key = base64.b64encode(rng.randbytes(16)).decode()
        req = run(["request", "127.0.0.1:%d" % port, "/v1/sessions/s1/ws?token=T&name=al%20ice", key], b"")
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.write(req)
        await writer.drain()
        head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 10)
        res = run(["check", key], head).decode().strip()
        other_key = base64.b64encode(bytes(16)).decode()
        res_wrong = run(["check", other_key], head).decode().strip()
        text = "h\u00e9llo \U0001F600".encode()
        writer.write(run(["build"], ("1 %s 0a0b0c0d\n2 %s 01020304\n9 %s 05060708\n" % (
            text.hex(), bytes(range(256)).hex() * 300, b"ping".hex())).encode()))
        await writer.drain()
        events, status = await read_frames(reader, "client", 3)
        writer.write(run(["build"], b"close 1000 - 0a0b0c0d\n"))
        await writer.drain()
        close_events, close_status = await read_frames(reader, "client", 1)
        writer.close()
        return res, res_wrong, events, status, close_events


async def websockets_client_vs_c_server():
    got = {}

    async def handle(reader, writer):
        try:
            head = await reader.readuntil(b"\r\n\r\n")
            lines = head.decode().split("\r\n")
            hdr = {}
            for ln in lines[1:]:
                if ":" in ln:
                    k, v = ln.split(":", 1)
                    hdr[k.strip().lower()] = v.strip()
            fields = [lines[0].split(" ")[0]] + [hdr.get(h, "-") for h in (
                "upgrade", "connection", "sec-websocket-version", "sec-websocket-key")]
            got["offered"] = hdr.get("sec-websocket-extensions", "")
            out = run(["upgrade"], ("\n".join(fields) + "\n").encode()).decode().strip().split(" ", 1)
            got["status"] = out
            if out[0] != "0":
                writer.write(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
                return
            writer.write(("HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                          "Sec-WebSocket-Accept: %s\r\n\r\n" % out[1]).encode())
            writer.write(run(["build"], ("1 %s -\n" % b'{"type":"welcome"}'.hex()).encode()))
            await writer.drain()
            got["events"] = await read_frames(reader, "server", 1)
            writer.write(run(["build"], ("close 1001 %s -\n" % b"bye".hex()).encode()))
            await writer.drain()
            got["close"] = await read_frames(reader, "server", 1)
        finally:
            writer.close()

    server = await asyncio.start_server(handle, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    received, code = None, None
    try:
        async with websockets.connect("ws://127.0.0.1:%d/v1/sessions/s1/ws?token=T" % port, open_timeout=10) as ws:
            received = await asyncio.wait_for(ws.recv(), 10)
            await ws.send("from python \u00e9")
            try:
                extra = await asyncio.wait_for(ws.recv(), 10)
                got["client_error"] = "unexpected message %r" % extra
            except websockets.ConnectionClosed as e:
                code = e.rcvd.code if e.rcvd else None
                got["client_error"] = "closed: %r" % e
    except Exception as e:
        got["client_error"] = repr(e)
    server.close()
    await server.wait_closed()
    return got, received, code


try:
    res, res_wrong, events, status, close_events = asyncio.run(
        asyncio.wait_for(c_client_vs_websockets_server(), 60))
    report(res.startswith("0 ") or res == "0", "interop.handshake.c_client_accepted_by_websockets", res)
    report(res_wrong.startswith("-1"), "interop.handshake.c_client_rejects_wrong_accept", res_wrong)
    want = [(1, "h\u00e9llo \U0001F600".encode(), 0), (2, bytes(range(256)) * 300, 0)]
    # websockets answers the ping with a pong: the echo and the pong can come in either order
    data_events = [e for e in events if e[0] in (1, 2)]
    pongs = [e for e in events if e[0] == 10]
    report(status == "END" and data_events == want and pongs == [(10, b"ping", 0)],
           "interop.frames.c_client_echo_via_websockets_server",
           "status %s, events %s" % (status, [(e[0], len(e[1])) for e in events]))
    report(close_events[:1] and close_events[0][0] == 8 and close_events[0][2] == 1000,
           "interop.close.websockets_server_answers_c_close", "got %s" % close_events)
except Exception as e:
    report(False, "interop.handshake.c_client_accepted_by_websockets", repr(e))

try:
    got, received, code = asyncio.run(asyncio.wait_for(websockets_client_vs_c_server(), 60))
    report(got.get("status", [""])[0] == "0" and received == '{"type":"welcome"}',
           "interop.handshake.websockets_client_accepted_by_c_server",
           "status %s, received %r, client error %s" % (got.get("status"), received, got.get("client_error")))
    ev, st = got.get("events", ([], "none"))
    report(st == "END" and ev[:1] == [(1, "from python \u00e9".encode(), 0)],
           "interop.frames.websockets_client_to_c_server", "status %s events %s" % (st, ev))
    cev, cst = got.get("close", ([], "none"))
    report(code == 1001 and any(e[0] == 8 for e in cev), "interop.close.c_server_close_seen_by_websockets",
           "client saw code %s (%s); server got %s" % (code, got.get("client_error"), cev))
except Exception as e:
    report(False, "interop.handshake.websockets_client_accepted_by_c_server", repr(e))

sys.exit(1 if failures else 0)
