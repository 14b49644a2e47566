/**
 * The teleoperation WebSocket protocol, version 1 — the TypeScript half of
 * `server/lfd_study/api/ws/protocol.py`. Control messages are JSON tagged by `op`; the
 * per-step frame is binary with a fixed little-endian header. Both halves are checked
 * against the same golden fixtures in `frontend/protocol-fixtures/`.
 */

import type { components } from "../api/schema.js";

export const PROTOCOL_VERSION = 1;
export const SUBPROTOCOL = "lfd.teleop.v1";
export const FRAME_KIND = 1;
export const HEADER_BYTES = 44;
export const BODY_BYTES = 12;
const FLAG_DONE = 1;
const FLAG_SUCCESS = 2;
const FLAG_HUMAN = 4;

export type Vec2 = [number, number];

// The message shapes are generated from the server's models (`MESSAGE_MODELS` in
// `protocol.py`, in the OpenAPI document's components): only the parsing is written here.
type Schemas = components["schemas"];
export type InputMapping = Schemas["InputMapping"];
export type InputDevice = Schemas["InputDevice"];
export type StartMessage = Schemas["StartMessage"];
export type CommandMessage = Schemas["CommandMessage"];
export type PingMessage = Schemas["PingMessage"];
export type TakeoverMessage = Schemas["TakeoverMessage"];
export type HandbackMessage = Schemas["HandbackMessage"];
export type ClientMessage = StartMessage | CommandMessage | PingMessage | TakeoverMessage | HandbackMessage;

/** The same JSON as the HTTP API's SceneSpecOut (one source: the server's colour render). */
export type SceneSpec = Schemas["SceneSpecOut"];
export type EpisodeMessage = Schemas["EpisodeMessage"];
export type AckMessage = Schemas["AckMessage"];
export type EndMessage = Schemas["EndMessage"];
export type PongMessage = Schemas["PongMessage"];
export type StatusMessage = Schemas["StatusMessage"];
export type ErrorMessage = Schemas["ErrorMessage"];
export type DriverMessage = Schemas["DriverMessage"];
export type ServerMessage =
  | EpisodeMessage
  | AckMessage
  | EndMessage
  | PongMessage
  | StatusMessage
  | DriverMessage
  | ErrorMessage;

/** Close codes (the server's `CloseCode`) the page acts on. */
export const CLOSE_SUPERSEDED = 4009;
export const CLOSE_UNAUTHENTICATED = 4005;

/** The experimenter's status, pushed over the socket and as server-sent events. */
export function parseStatus(data: Record<string, unknown>): StatusMessage {
  const status = data["status"];
  if (status !== "active" && status !== "paused" && status !== "withdrawn") {
    throw new ProtocolParseError("status: expected active, paused or withdrawn");
  }
  return { op: "status", status, message: str(data, "message") };
}

export interface Frame {
  episode: number;
  t: number;
  done: boolean;
  success: boolean;
  server_us: number;
  u: [number, number];
  /** rotation (rad), extension (cm), gripper x, gripper y (cm). */
  arm: [number, number, number, number];
  bodies: Array<[number, number, number]>;
  /** The participant (not the robot) chose `u` (intervention rollouts). */
  human: boolean;
}

export class ProtocolParseError extends Error {}

export function decodeFrame(buffer: ArrayBuffer): Frame {
  if (buffer.byteLength < HEADER_BYTES) throw new ProtocolParseError("frame shorter than its header");
  const view = new DataView(buffer);
  const kind = view.getUint8(0);
  const version = view.getUint8(1);
  if (kind !== FRAME_KIND || version !== PROTOCOL_VERSION) {
    throw new ProtocolParseError(`unexpected frame kind/version ${kind}/${version}`);
  }
  const n = view.getUint16(2, true);
  if (buffer.byteLength !== HEADER_BYTES + n * BODY_BYTES) {
    throw new ProtocolParseError("frame length does not match its body count");
  }
  const flags = view.getUint32(12, true);
  const bodies: Array<[number, number, number]> = [];
  for (let i = 0; i < n; i++) {
    const o = HEADER_BYTES + i * BODY_BYTES;
    bodies.push([view.getFloat32(o, true), view.getFloat32(o + 4, true), view.getFloat32(o + 8, true)]);
  }
  return {
    episode: view.getUint32(4, true),
    t: view.getUint32(8, true),
    done: (flags & FLAG_DONE) !== 0,
    success: (flags & FLAG_SUCCESS) !== 0,
    server_us: view.getUint32(16, true),
    u: [view.getFloat32(20, true), view.getFloat32(24, true)],
    arm: [
      view.getFloat32(28, true),
      view.getFloat32(32, true),
      view.getFloat32(36, true),
      view.getFloat32(40, true),
    ],
    bodies,
    human: (flags & FLAG_HUMAN) !== 0,
  };
}

function isObject(x: unknown): x is Record<string, unknown> {
  return typeof x === "object" && x !== null && !Array.isArray(x);
}
function num(o: Record<string, unknown>, k: string): number {
  const v = o[k];
  if (typeof v !== "number" || !Number.isFinite(v)) throw new ProtocolParseError(`${k}: expected a number`);
  return v;
}
/** Ids, steps and counts: the server's models refuse anything but an integer. */
function int(o: Record<string, unknown>, k: string): number {
  const v = num(o, k);
  if (!Number.isInteger(v)) throw new ProtocolParseError(`${k}: expected an integer`);
  return v;
}
function str(o: Record<string, unknown>, k: string): string {
  const v = o[k];
  if (typeof v !== "string") throw new ProtocolParseError(`${k}: expected a string`);
  return v;
}
function bool(o: Record<string, unknown>, k: string): boolean {
  const v = o[k];
  if (typeof v !== "boolean") throw new ProtocolParseError(`${k}: expected a boolean`);
  return v;
}
function vec2(v: unknown, k: string): Vec2 {
  if (!Array.isArray(v) || v.length !== 2 || !v.every((x) => typeof x === "number" && Number.isFinite(x))) {
    throw new ProtocolParseError(`${k}: expected [x, y]`);
  }
  return [v[0] as number, v[1] as number];
}

function parseScene(v: unknown): SceneSpec {
  if (!isObject(v)) throw new ProtocolParseError("scene: expected an object");
  const b = v["bounds"];
  if (!Array.isArray(b) || b.length !== 4 || !b.every((x) => typeof x === "number")) {
    throw new ProtocolParseError("scene.bounds: expected four numbers");
  }
  const bodies = v["bodies"];
  if (!Array.isArray(bodies)) throw new ProtocolParseError("scene.bodies: expected a list");
  return {
    bounds: [b[0] as number, b[1] as number, b[2] as number, b[3] as number],
    arm_base: vec2(v["arm_base"], "scene.arm_base"),
    base_radius: num(v, "base_radius"),
    arm_width: num(v, "arm_width"),
    gripper_radius: num(v, "gripper_radius"),
    success_distance: num(v, "success_distance"),
    table_color: str(v, "table_color"),
    object_color: str(v, "object_color"),
    object_edge_color: str(v, "object_edge_color"),
    arm_color: str(v, "arm_color"),
    gripper_color: str(v, "gripper_color"),
    success_color: str(v, "success_color"),
    bodies: bodies.map((s, i) => {
      if (!isObject(s) || !Array.isArray(s["vertices"])) {
        throw new ProtocolParseError(`scene.bodies[${i}]: expected {vertices}`);
      }
      return { vertices: s["vertices"].map((p, j) => vec2(p, `scene.bodies[${i}].vertices[${j}]`)) };
    }),
  };
}

/** Parse one server control message; unknown ops are errors the caller reports as events. */
export function parseServerMessage(text: string): ServerMessage {
  let data: unknown;
  try {
    data = JSON.parse(text);
  } catch {
    throw new ProtocolParseError("not JSON");
  }
  if (!isObject(data)) throw new ProtocolParseError("a message is a JSON object");
  const op = data["op"];
  switch (op) {
    case "episode":
      if (data["v"] !== PROTOCOL_VERSION) throw new ProtocolParseError("episode: unsupported version");
      return {
        op,
        v: 1,
        episode: int(data, "episode"),
        trajectory_id: int(data, "trajectory_id"),
        t: int(data, "t"),
        attempt: int(data, "attempt"),
        task: str(data, "task"),
        rate_hz: num(data, "rate_hz"),
        horizon: int(data, "horizon"),
        acked_t: int(data, "acked_t"),
        scene: parseScene(data["scene"]),
      };
    case "ack":
      return { op, trajectory_id: int(data, "trajectory_id"), t: int(data, "t") };
    case "end":
      return {
        op,
        trajectory_id: int(data, "trajectory_id"),
        t: int(data, "t"),
        success: bool(data, "success"),
        can_redo: bool(data, "can_redo"),
      };
    case "pong":
      return { op, id: int(data, "id") };
    case "status":
      return parseStatus(data);
    case "driver": {
      const driver = data["driver"];
      if (driver !== "human" && driver !== "robot") throw new ProtocolParseError("driver: expected human or robot");
      return { op, driver, t: int(data, "t") };
    }
    case "error":
      return { op, code: int(data, "code"), error: str(data, "error"), message: str(data, "message") };
    default:
      throw new ProtocolParseError(`unknown op ${JSON.stringify(op)}`);
  }
}

/** Clamp to [-1, 1] and drop non-finite values, so the client never sends what the server refuses. */
export function clampUnit(x: number): number {
  if (!Number.isFinite(x)) return 0;
  return Math.max(-1, Math.min(1, x));
}

/** A command's timing (the browser's clock, ms): see the server's `CommandMessage`. */
export interface CommandTiming {
  client_ms: number | null;
  frame_t: number | null;
  rtt_ms: number | null;
  shown_ms: number | null;
}

export const NO_TIMING: CommandTiming = { client_ms: null, frame_t: null, rtt_ms: null, shown_ms: null };

function ms(x: number | null): number | null {
  return x === null || !Number.isFinite(x) || x < 0 ? null : x;
}

export function encodeCommand(
  episode: number,
  trajectoryId: number,
  t: number,
  u: readonly [number, number],
  raw: readonly number[],
  timing: CommandTiming = NO_TIMING,
): string {
  const frame = timing.frame_t;
  const msg: CommandMessage = {
    op: "command",
    episode,
    trajectory_id: trajectoryId,
    t,
    u: [clampUnit(u[0]), clampUnit(u[1])],
    raw: raw.slice(0, 16).map((x) => (Number.isFinite(x) ? x : 0)),
    client_ms: ms(timing.client_ms),
    frame_t: frame !== null && Number.isInteger(frame) && frame >= 0 ? frame : null,
    rtt_ms: ms(timing.rtt_ms),
    shown_ms: ms(timing.shown_ms),
  };
  return JSON.stringify(msg);
}

/** Take over (`takeover`) or hand back (`handback`) from step `t` of an intervention episode. */
export function encodeDriverRequest(op: "takeover" | "handback", episode: number, t: number): string {
  const msg: TakeoverMessage | HandbackMessage = { op, episode, t };
  return JSON.stringify(msg);
}
