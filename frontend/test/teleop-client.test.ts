// The browser half of a take-over, a pause and a resume, against a fake socket.
import { test } from "node:test";
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { fileURLToPath } from "node:url";
import { dirname, join } from "node:path";
import type { SocketLike } from "../src/net/reconnect.js";
import type { InputSample, InputSource } from "../src/input/source.js";
import { DEFAULT_GAMEPAD_MAPPING } from "../src/input/source.js";
import { TeleopClient, type TeleopEvents } from "../src/teleop/client.js";

const here = dirname(fileURLToPath(import.meta.url));
const fixtures = join(here, "..", "..", "protocol-fixtures", "v1");
const server = JSON.parse(readFileSync(join(fixtures, "server_messages.json"), "utf8")) as { valid: Array<Record<string, unknown>> };
const episodeAt = (t: number): string => JSON.stringify({ ...server.valid.find((m) => m["op"] === "episode"), t, acked_t: t - 1 });

class FakeSocket implements SocketLike {
  binaryType: BinaryType = "blob";
  readyState = 0;
  sent: Array<Record<string, unknown>> = [];
  onopen: ((ev: Event) => unknown) | null = null;
  onclose: ((ev: CloseEvent) => unknown) | null = null;
  onerror: ((ev: Event) => unknown) | null = null;
  onmessage: ((ev: MessageEvent) => unknown) | null = null;
  send(d: string): void {
    this.sent.push(JSON.parse(d) as Record<string, unknown>);
  }
  close(): void {
    this.readyState = 3;
  }
  open(): void {
    this.readyState = 1;
    this.onopen?.({} as Event);
  }
  text(data: string): void {
    this.onmessage?.({ data } as MessageEvent);
  }
  drop(code: number, reason = ""): void {
    this.readyState = 3;
    this.onclose?.({ code, reason } as CloseEvent);
  }
}

class FakePad implements InputSource {
  readonly device = "gamepad" as const;
  button = false;
  id(): string {
    return "fake pad";
  }
  mapping(): typeof DEFAULT_GAMEPAD_MAPPING {
    return DEFAULT_GAMEPAD_MAPPING;
  }
  poll(): InputSample {
    return { u: [0.5, 1], raw: [0.5, 1], anyButton: this.button };
  }
}

function setup(): { socket: FakeSocket; client: TeleopClient; pad: FakePad; seen: string[] } {
  const socket = new FakeSocket();
  const pad = new FakePad();
  const seen: string[] = [];
  const events: TeleopEvents = {
    episode: (ep) => seen.push(`episode ${ep.t}`),
    frame: () => {},
    ack: () => {},
    end: () => {},
    connection: () => {},
    error: (m, fatal) => seen.push(`error ${fatal ? "fatal" : ""} ${m}`),
    superseded: () => seen.push("superseded"),
    status: (s) => seen.push(`status ${s.status}`),
    held: (on) => seen.push(on ? "held" : "released"),
    sample: () => {},
  };
  const client = new TeleopClient(() => socket, pad, events);
  client.connect();
  socket.open();
  return { socket, client, pad, seen };
}

const commands = (s: FakeSocket): number => s.sent.filter((m) => m["op"] === "command").length;

test("a resumed episode is held until a gamepad button is pressed (an edge, not a level)", () => {
  const { socket, client, pad, seen } = setup();
  client.begin(true);
  assert.equal(socket.sent[0]?.["op"], "start");
  pad.button = true; // held down since before the resume: not a press
  socket.text(episodeAt(12));
  client.tick();
  client.tick();
  assert.equal(commands(socket), 0, "nothing is sent while held");
  pad.button = false;
  client.tick();
  pad.button = true;
  client.tick(); // the press releases; the next tick sends
  client.tick();
  assert.equal(commands(socket), 1);
  assert.equal(socket.sent[1]?.["t"], 12);
  assert.deepEqual(seen, ["episode 12", "held", "released"]);
  client.dispose();
});

test("a start the participant asked for runs at once; a pause stops the ticks", () => {
  const { socket, client, seen } = setup();
  client.begin();
  socket.text(episodeAt(4));
  client.tick();
  assert.equal(commands(socket), 1);
  socket.text(JSON.stringify({ op: "status", status: "paused", message: "paused" }));
  socket.text(JSON.stringify({ op: "status", status: "paused", message: "paused" }));
  client.tick();
  assert.equal(commands(socket), 1, "no command while paused");
  assert.deepEqual(seen, ["episode 4", "status paused", "status paused"]);
  client.dispose();
});

test("a take-over is reported once and any other application close is not final", () => {
  const { socket, client, seen } = setup();
  client.begin();
  socket.text(JSON.stringify({ op: "error", code: 4009, error: "superseded", message: "open in another tab" }));
  socket.drop(4009, "superseded");
  assert.deepEqual(seen, ["superseded"]);
  client.dispose();
  const other = setup();
  other.socket.drop(4010, "study_error");
  assert.deepEqual(other.seen, ["error fatal The connection closed (4010)."]);
  other.client.dispose();
});
