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
    by mws with the close code websockets itself would use.
Prints PASS/FAIL/SKIP lines.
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
    print("SKIP interop.ws: python3-websockets is not available (%s)" % e)
    sys.exit(0)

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
bad = [k for k in (base64.b64encode(bytes(rng.getrandbits(8) for _ in range(16))).decode() for _ in range(50))
       if run(["accept", k], b"").decode().strip() != accept_key(k)]
bad += [k for k in ["dGhlIHNhbXBsZSBub25jZQ=="] if run(["accept", k], b"").decode().strip() != accept_key(k)]
report(not bad, "interop.ws.accept_key", "differs for %s" % bad[:3])

# 2. websockets -> mws
SIZES = [0, 1, 2, 125, 126, 127, 1000, 65535, 65536, 70000]


def random_text(n):
    # random code points from every UTF-8 length class, about n bytes
    out = []
    size = 0
    while size < n:
        c = rng.choice([rng.randrange(0x20, 0x7f), rng.randrange(0x80, 0x800), rng.randrange(0x800, 0xd800),
                        rng.randrange(0xe000, 0x10000), rng.randrange(0x10000, 0x110000)])
        ch = chr(c)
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
        data = random_text(n) if text else bytes(rng.getrandbits(8) for _ in range(n))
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
        data = random_text(n) if op == 1 else bytes(rng.getrandbits(8) for _ in range(n))
        m = bytes(rng.getrandbits(8) for _ in range(4)).hex() if mask else "-"
        spec.append("%d %s %s" % (op, data.hex() or "-", m))
        expect.append((op, data))
    for code, reason in ((1000, ""), (1001, "going away"), (3001, "\u00e9" * 70), (0, "")):
        m = bytes(rng.getrandbits(8) for _ in range(4)).hex() if mask else "-"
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

sys.exit(1 if failures else 0)
