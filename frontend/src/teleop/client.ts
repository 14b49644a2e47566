/**
 * The browser half of a teleoperation episode: one command per control tick, only for the
 * step the last frame showed, never more than one in flight, nothing queued while offline.
 * After a reconnect it sends `start` again and continues from the step the server names —
 * but an episode the client (re)started by itself (a reload, a reconnect) is *held*: its
 * frame is shown and nothing is sent until the participant presses Continue or a gamepad
 * button (`release`), so the clock never runs with nobody at the controls.
 */
import {
  decodeFrame,
  encodeCommand,
  encodeDriverRequest,
  parseServerMessage,
  ProtocolParseError,
  type DriverMessage,
  type EndMessage,
  type EpisodeMessage,
  type Frame,
  type StartMessage,
  type StatusMessage,
  CLOSE_SUPERSEDED,
} from "../protocol/teleop.js";
import { ReconnectingSocket, type SocketFactory } from "../net/reconnect.js";
import type { InputSample, InputSource } from "../input/source.js";

export type ConnectionStatus = "connecting" | "open" | "reconnecting" | "closed";

export interface TeleopEvents {
  episode(ep: EpisodeMessage): void;
  frame(f: Frame, rttMs: number | null): void;
  ack(t: number): void;
  end(e: EndMessage): void;
  connection(s: ConnectionStatus, detail: string): void;
  /** A server error or an unparseable message; `fatal` when the socket will not come back. */
  error(message: string, fatal: boolean): void;
  /** Another tab (or device) took the study over; this socket is closed until taken back. */
  superseded(message: string): void;
  /** The experimenter paused or resumed the participant (resumed: `begin()` goes on). */
  status(s: StatusMessage): void;
  /** Held at a resumed episode's step until `release()` (true), or released (false). */
  held(on: boolean): void;
  /** The sample sent with each command (for the on-screen command indicator). */
  sample(s: InputSample): void;
  /** Intervention episodes: who drives from step `t` on (the server's decision). */
  driver?(d: DriverMessage): void;
}

export class TeleopClient {
  private readonly socket: ReconnectingSocket;
  private episode: EpisodeMessage | null = null;
  private t = 0;
  private inFlight: { t: number; sentAt: number } | null = null;
  private running = false;
  private wanted = false;
  /** The next episode message is held (the client started it by itself). */
  private holdNext = true;
  private holding = false;
  /** A gamepad button seen up while holding: the next press releases (an edge, not a level). */
  private buttonUp = false;
  private timer: ReturnType<typeof setInterval> | null = null;
  /** Latency stamps sent with each command: the last round trip, when its frame was shown. */
  private lastRtt: number | null = null;
  private shownAt: number | null = null;

  constructor(
    factory: SocketFactory,
    private source: InputSource,
    private readonly events: TeleopEvents,
    private readonly now: () => number = () => performance.now(),
  ) {
    this.socket = new ReconnectingSocket(factory, {
      onOpen: () => {
        this.events.connection("open", "");
        if (this.wanted) {
          this.holdNext = true; // a reconnect resumes held
          this.sendStart();
        }
      },
      onText: (text) => this.onText(text),
      onBinary: (data) => this.onBinary(data),
      onClose: (code, reason, willRetry) => {
        // Whatever was in flight is void: the server will say where the episode stands.
        this.running = false;
        this.inFlight = null;
        this.events.connection(willRetry ? "reconnecting" : "closed", `${code} ${reason}`.trim());
        if (code === CLOSE_SUPERSEDED && !this.superseded) {
          this.superseded = true;
          this.events.superseded(reason);
        } else if (!willRetry && code !== CLOSE_SUPERSEDED && !this.errored && code !== 1000) {
          // A close with no error message before it: the page still finds its way on.
          this.events.error(`The connection closed (${code}).`, true);
        }
      },
    });
  }

  private superseded = false;
  /** The server said why it closes (an `error` message): its close needs no second word. */
  private errored = false;

  connect(): void {
    this.events.connection("connecting", "");
    this.socket.start();
  }

  setSource(source: InputSource): void {
    this.source = source;
  }

  /**
   * Start (or resume) the current episode. `held`: the client starts it by itself (a
   * reload) and waits for `release()`; otherwise the participant asked (Begin, Continue).
   */
  begin(held = false): void {
    this.wanted = true;
    this.holdNext = held;
    if (this.socket.isOpen) this.sendStart();
  }

  /** Continue a held episode: commands flow from the next tick. */
  release(): void {
    if (!this.holding) return;
    this.holding = false;
    this.events.held(false);
  }

  get isHeld(): boolean {
    return this.holding;
  }

  get currentT(): number {
    return this.t;
  }

  private sendStart(): void {
    const msg: StartMessage = {
      op: "start",
      v: 1,
      input: { device: this.source.device, id: this.source.id(), mapping: this.source.mapping() },
    };
    this.socket.send(JSON.stringify(msg));
  }

  private startTicking(rateHz: number): void {
    if (this.timer !== null) clearInterval(this.timer);
    this.timer = setInterval(() => this.tick(), 1000 / rateHz);
  }

  /** One control tick: send the held command for step t, unless one is still in flight. */
  tick(): void {
    const ep = this.episode;
    if (!this.running || ep === null || this.inFlight !== null) return;
    const sample = this.source.poll() ?? { u: [0, 0] as [number, number], raw: [], anyButton: false };
    this.events.sample(sample);
    if (this.holding) {
      if (!sample.anyButton) this.buttonUp = true;
      else if (this.buttonUp && this.source.device === "gamepad") this.release();
      return;
    }
    const now = this.now();
    const timing = { client_ms: now, frame_t: this.t, rtt_ms: this.lastRtt, shown_ms: this.shownAt };
    if (this.socket.send(encodeCommand(ep.episode, ep.trajectory_id, this.t, sample.u, sample.raw, timing))) {
      this.inFlight = { t: this.t, sentAt: now };
    }
  }

  /** Intervention episodes: ask to drive (`takeover`) or give the robot back (`handback`). */
  requestDriver(op: "takeover" | "handback"): boolean {
    const ep = this.episode;
    if (!this.running || ep === null || this.holding) return false;
    return this.socket.send(encodeDriverRequest(op, ep.episode, this.t));
  }

  private onText(text: string): void {
    let msg;
    try {
      msg = parseServerMessage(text);
    } catch (err) {
      this.events.error(err instanceof ProtocolParseError ? err.message : "bad message", false);
      return;
    }
    switch (msg.op) {
      case "episode":
        this.episode = msg;
        this.t = msg.t;
        this.inFlight = null;
        this.lastRtt = null;
        this.shownAt = null;
        this.running = true;
        // Started by the client itself (a reload, a reconnect, a restart's new attempt):
        // held until the participant is back at the controls.
        this.holding = this.holdNext;
        this.holdNext = true;
        this.buttonUp = false;
        this.startTicking(msg.rate_hz);
        this.events.episode(msg);
        if (msg.acked_t >= 0) this.events.ack(msg.acked_t);
        if (this.holding) this.events.held(true);
        break;
      case "ack":
        if (this.episode !== null && msg.trajectory_id === this.episode.trajectory_id) this.events.ack(msg.t);
        break;
      case "end":
        this.running = false;
        this.wanted = false;
        this.events.end(msg);
        break;
      case "error":
        this.running = false;
        this.errored = true;
        if (msg.code === CLOSE_SUPERSEDED) {
          this.superseded = true;
          this.events.superseded(msg.message);
        } else this.events.error(msg.message, msg.code >= 4000 && msg.code <= 4999);
        break;
      case "status":
        if (msg.status !== "active") {
          // Nothing more is executed; the page resumes with `begin()` once resumed.
          this.running = false;
          this.inFlight = null;
          this.holding = false;
        }
        this.events.status(msg);
        break;
      case "driver":
        this.events.driver?.(msg);
        break;
      case "pong":
        break;
    }
  }

  private onBinary(data: ArrayBuffer): void {
    let frame: Frame;
    try {
      frame = decodeFrame(data);
    } catch (err) {
      this.events.error(err instanceof ProtocolParseError ? err.message : "bad frame", false);
      return;
    }
    if (this.episode === null || frame.episode !== this.episode.episode) return; // stale episode
    let rtt: number | null = null;
    if (this.inFlight !== null && frame.t === this.inFlight.t + 1) {
      rtt = this.now() - this.inFlight.sentAt;
      this.inFlight = null;
    }
    this.t = frame.t;
    if (frame.done) this.running = false;
    if (rtt !== null) this.lastRtt = rtt;
    this.events.frame(frame, rtt);
    this.shownAt = this.now(); // handed to the canvas, which draws it on the next animation frame
  }

  dispose(): void {
    if (this.timer !== null) clearInterval(this.timer);
    this.socket.stop(1000, "page closed");
  }
}

export function browserSocketFactory(subprotocol: string): SocketFactory {
  const url = `${location.protocol === "https:" ? "wss:" : "ws:"}//${location.host}/ws/teleop`;
  return () => new WebSocket(url, subprotocol);
}
