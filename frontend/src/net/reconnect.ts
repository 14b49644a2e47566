/**
 * A WebSocket that reconnects with exponential backoff and full jitter (after partysocket),
 * with one deliberate difference: nothing is queued while offline. Joystick commands are
 * only meaningful for the step they were made for, so `send` on a closed socket drops the
 * message and returns false; after a reconnect the caller asks the server where the episode
 * stands (`onOpen`) and continues from there.
 */

export interface SocketLike {
  binaryType: BinaryType;
  readonly readyState: number;
  send(data: string): void;
  close(code?: number, reason?: string): void;
  onopen: ((ev: Event) => unknown) | null;
  onclose: ((ev: CloseEvent) => unknown) | null;
  onerror: ((ev: Event) => unknown) | null;
  onmessage: ((ev: MessageEvent) => unknown) | null;
}

export type SocketFactory = () => SocketLike;

export interface BackoffOptions {
  minDelayMs: number;
  maxDelayMs: number;
  factor: number;
  /** Stop after this many consecutive failures (Infinity = never). */
  maxRetries: number;
  random: () => number;
}

export const DEFAULT_BACKOFF: BackoffOptions = {
  minDelayMs: 250,
  maxDelayMs: 8000,
  factor: 2,
  maxRetries: Infinity,
  random: Math.random,
};

/** Delay before retry number `attempt` (0-based): uniform in [0, min(max, min*factor^attempt)]. */
export function backoffDelay(attempt: number, o: BackoffOptions): number {
  const cap = Math.min(o.maxDelayMs, o.minDelayMs * Math.pow(o.factor, attempt));
  return Math.max(o.minDelayMs / 2, o.random() * cap);
}

export interface ReconnectingHandlers {
  onOpen(): void;
  onText(text: string): void;
  onBinary(data: ArrayBuffer): void;
  /** `willRetry` false when the server closed with an application code (4000–4999) or we gave up. */
  onClose(code: number, reason: string, willRetry: boolean): void;
}

const OPEN = 1;

export class ReconnectingSocket {
  private socket: SocketLike | null = null;
  private attempt = 0;
  private timer: ReturnType<typeof setTimeout> | null = null;
  private stopped = false;

  constructor(
    private readonly factory: SocketFactory,
    private readonly handlers: ReconnectingHandlers,
    private readonly options: BackoffOptions = DEFAULT_BACKOFF,
    // Wrapped: a bare `setTimeout` called as a method throws "Illegal invocation" in browsers.
    private readonly schedule: (fn: () => void, ms: number) => ReturnType<typeof setTimeout> = (fn, ms) =>
      setTimeout(fn, ms),
  ) {}

  start(): void {
    this.stopped = false;
    this.connect();
  }

  get isOpen(): boolean {
    return this.socket !== null && this.socket.readyState === OPEN;
  }

  /** Send now or not at all: returns false (and drops the message) when not connected. */
  send(text: string): boolean {
    if (!this.isOpen || this.socket === null) return false;
    this.socket.send(text);
    return true;
  }

  stop(code = 1000, reason = "done"): void {
    this.stopped = true;
    if (this.timer !== null) clearTimeout(this.timer);
    this.timer = null;
    const s = this.socket;
    this.socket = null;
    if (s !== null) s.close(code, reason);
  }

  private connect(): void {
    const s = this.factory();
    s.binaryType = "arraybuffer";
    this.socket = s;
    s.onopen = () => {
      this.attempt = 0;
      this.handlers.onOpen();
    };
    s.onmessage = (ev: MessageEvent) => {
      if (typeof ev.data === "string") this.handlers.onText(ev.data);
      else if (ev.data instanceof ArrayBuffer) this.handlers.onBinary(ev.data);
    };
    s.onerror = () => {
      /* a close event always follows */
    };
    s.onclose = (ev: CloseEvent) => {
      if (this.socket !== s) return;
      this.socket = null;
      // Application codes are final verdicts (bad input, another tab took over...).
      const final = this.stopped || (ev.code >= 4000 && ev.code <= 4999);
      const willRetry = !final && this.attempt < this.options.maxRetries;
      this.handlers.onClose(ev.code, ev.reason, willRetry);
      if (willRetry) {
        const delay = backoffDelay(this.attempt, this.options);
        this.attempt += 1;
        this.timer = this.schedule(() => {
          this.timer = null;
          if (!this.stopped) this.connect();
        }, delay);
      }
    };
  }
}
