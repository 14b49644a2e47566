/**
 * The teleoperation WebSocket protocol, version 1 — the TypeScript half of
 * `server/lfd_study/api/ws/protocol.py`. Control messages are JSON tagged by `op`; the
 * per-step frame is binary with a fixed little-endian header. Both halves are checked
 * against the same golden fixtures in `frontend/protocol-fixtures/`.
 */

export const PROTOCOL_VERSION = 1;
export const SUBPROTOCOL = "lfd.teleop.v1";
export const FRAME_KIND = 1;
export const HEADER_BYTES = 44;
export const BODY_BYTES = 12;
const FLAG_DONE = 1;
const FLAG_SUCCESS = 2;

export type Vec2 = readonly [number, number];

export interface InputMapping {
  rotation: string;
  extension: string;
  invert_rotation: boolean;
  invert_extension: boolean;
  dead_zone: number;
}

export interface InputDevice {
  device: "gamepad" | "keyboard";
  id: string;
  mapping: InputMapping;
}

export interface StartMessage {
  op: "start";
  v: 1;
  input: InputDevice;
}
export interface CommandMessage {
  op: "command";
  episode: number;
  trajectory_id: number;
  t: number;
  u: [number, number];
  raw: number[];
}
export interface PingMessage {
  op: "ping";
  id: number;
}
export type ClientMessage = StartMessage | CommandMessage | PingMessage;

export interface ShapeSpec {
  /** Polygon vertices in the body's frame, centimetres. */
  vertices: Vec2[];
  color: string;
}

export interface SceneSpec {
  /** Workspace extent in centimetres: [xmin, ymin, xmax, ymax]. */
  bounds: [number, number, number, number];
  arm_base: Vec2;
  gripper_width: number;
  gripper_length: number;
  arm_width: number;
  bodies: ShapeSpec[];
  background: string;
  arm_color: string;
  gripper_color: string;
}

export interface WelcomeMessage {
  op: "welcome";
  v: 1;
  rate_hz: number;
  horizon: number;
  task: string;
}
export interface EpisodeMessage {
  op: "episode";
  episode: number;
  trajectory_id: number;
  t: number;
  attempt: number;
  scene: SceneSpec;
}
export interface AckMessage {
  op: "ack";
  trajectory_id: number;
  t: number;
}
export interface EndMessage {
  op: "end";
  trajectory_id: number;
  t: number;
  success: boolean;
  can_redo: boolean;
}
export interface PongMessage {
  op: "pong";
  id: number;
}
export interface ErrorMessage {
  op: "error";
  code: number;
  error: string;
  message: string;
}
export type ServerMessage =
  | WelcomeMessage
  | EpisodeMessage
  | AckMessage
  | EndMessage
  | PongMessage
  | ErrorMessage;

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
    gripper_width: num(v, "gripper_width"),
    gripper_length: num(v, "gripper_length"),
    arm_width: num(v, "arm_width"),
    background: str(v, "background"),
    arm_color: str(v, "arm_color"),
    gripper_color: str(v, "gripper_color"),
    bodies: bodies.map((s, i) => {
      if (!isObject(s) || !Array.isArray(s["vertices"])) {
        throw new ProtocolParseError(`scene.bodies[${i}]: expected {vertices, color}`);
      }
      return { vertices: s["vertices"].map((p, j) => vec2(p, `scene.bodies[${i}].vertices[${j}]`)), color: str(s, "color") };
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
    case "welcome":
      return { op, v: 1, rate_hz: num(data, "rate_hz"), horizon: num(data, "horizon"), task: str(data, "task") };
    case "episode":
      return {
        op,
        episode: num(data, "episode"),
        trajectory_id: num(data, "trajectory_id"),
        t: num(data, "t"),
        attempt: num(data, "attempt"),
        scene: parseScene(data["scene"]),
      };
    case "ack":
      return { op, trajectory_id: num(data, "trajectory_id"), t: num(data, "t") };
    case "end":
      return {
        op,
        trajectory_id: num(data, "trajectory_id"),
        t: num(data, "t"),
        success: bool(data, "success"),
        can_redo: bool(data, "can_redo"),
      };
    case "pong":
      return { op, id: num(data, "id") };
    case "error":
      return { op, code: num(data, "code"), error: str(data, "error"), message: str(data, "message") };
    default:
      throw new ProtocolParseError(`unknown op ${JSON.stringify(op)}`);
  }
}

/** Clamp to [-1, 1] and drop non-finite values, so the client never sends what the server refuses. */
export function clampUnit(x: number): number {
  if (!Number.isFinite(x)) return 0;
  return Math.max(-1, Math.min(1, x));
}

export function encodeCommand(
  episode: number,
  trajectoryId: number,
  t: number,
  u: readonly [number, number],
  raw: readonly number[],
): string {
  const msg: CommandMessage = {
    op: "command",
    episode,
    trajectory_id: trajectoryId,
    t,
    u: [clampUnit(u[0]), clampUnit(u[1])],
    raw: raw.slice(0, 16).map((x) => (Number.isFinite(x) ? x : 0)),
  };
  return JSON.stringify(msg);
}
