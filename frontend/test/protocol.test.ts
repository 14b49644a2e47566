// Golden fixtures shared with tests/api/test_ws_protocol.py: both halves must agree byte for byte.
import { test } from "node:test";
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { fileURLToPath } from "node:url";
import { dirname, join } from "node:path";
import {
  decodeFrame,
  encodeCommand,
  encodeDriverRequest,
  parseServerMessage,
  ProtocolParseError,
  clampUnit,
  type CommandTiming,
  type ServerMessage,
} from "../src/protocol/teleop.js";
import { backoffDelay, DEFAULT_BACKOFF, ReconnectingSocket, type SocketLike } from "../src/net/reconnect.js";
import { applyDeadZone, GamepadSource } from "../src/input/source.js";

const here = dirname(fileURLToPath(import.meta.url));
// .test-build/test -> frontend/
const fixtures = join(here, "..", "..", "protocol-fixtures", "v1");
const readJson = (name: string): unknown => JSON.parse(readFileSync(join(fixtures, name), "utf8"));

test("decodes the golden frame exactly as Python encoded it", () => {
  const bin = readFileSync(join(fixtures, "frame.bin"));
  const ab = bin.buffer.slice(bin.byteOffset, bin.byteOffset + bin.byteLength) as ArrayBuffer;
  assert.deepEqual(decodeFrame(ab), readJson("frame.json"));
});

test("rejects truncated and mislabelled frames", () => {
  const bin = readFileSync(join(fixtures, "frame.bin"));
  const ab = bin.buffer.slice(bin.byteOffset, bin.byteOffset + bin.byteLength) as ArrayBuffer;
  assert.throws(() => decodeFrame(ab.slice(0, ab.byteLength - 1)), ProtocolParseError);
  assert.throws(() => decodeFrame(ab.slice(0, 10)), ProtocolParseError);
  const bad = ab.slice(0);
  new DataView(bad).setUint8(1, 9);
  assert.throws(() => decodeFrame(bad), ProtocolParseError);
});

test("encodes the golden command message", () => {
  const fx = readJson("client_messages.json") as { valid: Array<{ name: string; message: Record<string, unknown> }> };
  const cmd = fx.valid.find((m) => m.name === "command");
  assert.ok(cmd);
  const m = cmd.message as { episode: number; trajectory_id: number; t: number; u: [number, number]; raw: number[] };
  assert.deepEqual(JSON.parse(encodeCommand(m.episode, m.trajectory_id, m.t, m.u, m.raw)), cmd.message);
  const timed = fx.valid.find((x) => x.name === "command_timed");
  assert.ok(timed);
  const n = timed.message as unknown as typeof m & CommandTiming;
  assert.deepEqual(JSON.parse(encodeCommand(n.episode, n.trajectory_id, n.t, n.u, n.raw, n)), timed.message);
  for (const op of ["takeover", "handback"] as const) {
    const want = fx.valid.find((x) => x.name === op);
    assert.ok(want);
    const w = want.message as { episode: number; t: number };
    assert.deepEqual(JSON.parse(encodeDriverRequest(op, w.episode, w.t)), want.message);
  }
});

test("never encodes what the server would refuse", () => {
  const parsed = JSON.parse(encodeCommand(1, 2, 3, [Number.NaN, 7], [Infinity]));
  assert.deepEqual(parsed.u, [0, 1]);
  assert.deepEqual(parsed.raw, [0]);
  assert.equal(clampUnit(-3), -1);
});

test("parses every valid server fixture and refuses the invalid ones", () => {
  // The Python half encodes each of its server message models to exactly these texts.
  const fx = readJson("server_messages.json") as { valid: Array<{ op: string }>; invalid: string[] };
  const ops: Array<ServerMessage["op"]> = ["ack", "driver", "end", "episode", "error", "pong", "status"];
  assert.deepEqual(fx.valid.map((m) => m.op).sort(), ops, "one fixture for every server message");
  for (const m of fx.valid) assert.deepEqual(parseServerMessage(JSON.stringify(m)), m);
  for (const text of fx.invalid) assert.throws(() => parseServerMessage(text), ProtocolParseError, text);
});

test("backoff grows exponentially, is jittered and capped", () => {
  const o = { ...DEFAULT_BACKOFF, random: () => 1 };
  assert.equal(backoffDelay(0, o), 250);
  assert.equal(backoffDelay(3, o), 2000);
  assert.equal(backoffDelay(30, o), 8000);
  const low = { ...DEFAULT_BACKOFF, random: () => 0 };
  assert.equal(backoffDelay(5, low), 125);
});

class FakeSocket implements SocketLike {
  binaryType: BinaryType = "blob";
  readyState = 0;
  sent: string[] = [];
  onopen: ((ev: Event) => unknown) | null = null;
  onclose: ((ev: CloseEvent) => unknown) | null = null;
  onerror: ((ev: Event) => unknown) | null = null;
  onmessage: ((ev: MessageEvent) => unknown) | null = null;
  send(d: string): void {
    this.sent.push(d);
  }
  close(): void {
    this.readyState = 3;
  }
  open(): void {
    this.readyState = 1;
    this.onopen?.({} as Event);
  }
  drop(code: number): void {
    this.readyState = 3;
    this.onclose?.({ code, reason: "" } as CloseEvent);
  }
}

test("reconnects after a drop, drops sends while offline, and stops on application codes", () => {
  const sockets: FakeSocket[] = [];
  const scheduled: Array<() => void> = [];
  const closes: Array<[number, boolean]> = [];
  let opens = 0;
  const rs = new ReconnectingSocket(
    () => {
      const s = new FakeSocket();
      sockets.push(s);
      return s;
    },
    { onOpen: () => opens++, onText: () => {}, onBinary: () => {}, onClose: (c, _r, w) => closes.push([c, w]) },
    { ...DEFAULT_BACKOFF, random: () => 0.5 },
    (fn) => {
      scheduled.push(fn);
      return 0 as unknown as ReturnType<typeof setTimeout>;
    },
  );
  rs.start();
  sockets[0]!.open();
  assert.equal(rs.send("a"), true);
  sockets[0]!.drop(1006);
  assert.equal(rs.send("stale"), false, "nothing is queued while offline");
  assert.equal(scheduled.length, 1);
  scheduled[0]!();
  sockets[1]!.open();
  assert.equal(opens, 2);
  assert.deepEqual(sockets[1]!.sent, [], "the stale command was not replayed");
  sockets[1]!.drop(4003);
  assert.deepEqual(closes, [[1006, true], [4003, false]]);
  assert.equal(scheduled.length, 1, "no retry after an application close code");
});

test("gamepad source applies mapping, inversion and dead zone", () => {
  const pad = {
    index: 0,
    connected: true,
    id: "Fake Pad",
    mapping: "standard",
    axes: [0.1, -1, 0.5, 0],
    buttons: [{ pressed: false }, { pressed: true }],
  } as unknown as Gamepad;
  const src = GamepadSource.first(() => [pad]);
  assert.ok(src);
  const s = src.poll();
  assert.ok(s);
  assert.deepEqual(s.u, [-0, 1]);
  assert.equal(s.anyButton, true);
  src.setMapping({ ...src.mapping(), rotation: "axis2", invert_rotation: false });
  assert.ok(Math.abs(src.poll()!.u[0] - (0.5 - 0.15) / 0.85) < 1e-12);
  assert.equal(applyDeadZone(Number.NaN, 0.1), 0);
});
