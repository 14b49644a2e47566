/**
 * The experimenter's pause, resume and withdrawal, pushed by the server as server-sent
 * events (`/api/participant/events`, each event's data a `StatusMessage` as the teleop
 * socket sends it). The browser's EventSource reopens the stream by itself after each end
 * (the server ends streams every few seconds and at a restart), so a page never has to poll.
 */
import { parseStatus, ProtocolParseError, type StatusMessage } from "../protocol/teleop.js";

export type StudyStatus = StatusMessage["status"];

export class StatusEvents {
  private source: EventSource | null = null;
  private current: StudyStatus = "active";
  private waiters: Array<() => void> = [];

  constructor(private readonly changed: (s: StatusMessage) => void) {}

  start(url = "/api/participant/events"): void {
    if (this.source !== null) return;
    const es = new EventSource(url);
    this.source = es;
    es.addEventListener("status", (ev: MessageEvent) => {
      let msg: StatusMessage;
      try {
        const data: unknown = JSON.parse(String(ev.data));
        if (typeof data !== "object" || data === null) return;
        msg = parseStatus(data as Record<string, unknown>);
      } catch (err) {
        if (err instanceof ProtocolParseError || err instanceof SyntaxError) return;
        throw err;
      }
      if (msg.status === this.current) return;
      this.current = msg.status;
      if (msg.status === "active") {
        const waiting = this.waiters;
        this.waiters = [];
        waiting.forEach((w) => w());
      }
      this.changed(msg);
    });
  }

  get status(): StudyStatus {
    return this.current;
  }

  /** Resolves once the participant is active (at once when they are). */
  whenActive(): Promise<void> {
    if (this.current === "active") return Promise.resolve();
    return new Promise((resolve) => this.waiters.push(resolve));
  }
}
