/**
 * The interaction log: the tab hidden or shown, the window blurred or focused, fullscreen
 * entered or left — each with the phase and the trajectory on screen and the browser's
 * clock. Events are batched over HTTP (every few seconds), not the teleop socket, so they
 * arrive whatever page is open; when the page is hidden or unloaded the queue goes out with
 * `sendBeacon` (text/plain, which it may send without a preflight), the only request a
 * closing page can still make. A random page id and a sequence number make a batch sent
 * twice (beacon after a fetch that did arrive) count once on the server.
 */
import { api, INTERACTIONS_BEACON_URL } from "../api/client.js";

type EventName = "hidden" | "visible" | "blur" | "focus" | "fullscreen_enter" | "fullscreen_exit" | "pagehide";

export interface Where {
  /** The participant's phase the page shows (negative: none, nothing is logged). */
  phase_index: number;
  trajectory_id: number | null;
}

interface Logged {
  seq: number;
  event: EventName;
  phase_index: number;
  trajectory_id: number | null;
  t: number;
}

const FLUSH_MS = 3000;
const MAX_BATCH = 200;

function pageId(): string {
  const bytes = new Uint8Array(12);
  crypto.getRandomValues(bytes);
  return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

/** Start logging for this page; `where` says what is on screen at each event. */
export function startInteractionLog(where: () => Where): void {
  const clientId = pageId();
  let seq = 0;
  let queue: Logged[] = [];
  let sending = false;

  const record = (event: EventName): void => {
    const w = where();
    if (w.phase_index < 0) return;
    queue.push({ seq: seq++, event, phase_index: w.phase_index, trajectory_id: w.trajectory_id, t: Date.now() });
    if (queue.length > 4 * MAX_BATCH) queue = queue.slice(-4 * MAX_BATCH); // a long offline spell
  };

  const flush = (): void => {
    if (sending || queue.length === 0) return;
    const batch = queue.slice(0, MAX_BATCH);
    sending = true;
    api.logInteractions({ client_id: clientId, events: batch }).then(
      () => {
        queue = queue.filter((e) => !batch.includes(e));
        sending = false;
      },
      () => {
        sending = false; // kept; the next flush (or the beacon) retries
      },
    );
  };

  const beacon = (): void => {
    if (queue.length === 0) return;
    const body = JSON.stringify({ client_id: clientId, events: queue.slice(0, MAX_BATCH) });
    if (navigator.sendBeacon(INTERACTIONS_BEACON_URL, new Blob([body], { type: "text/plain" }))) {
      queue = queue.slice(MAX_BATCH);
    }
  };

  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "hidden") {
      record("hidden");
      beacon();
    } else {
      record("visible");
      flush();
    }
  });
  window.addEventListener("blur", () => record("blur"));
  window.addEventListener("focus", () => record("focus"));
  document.addEventListener("fullscreenchange", () =>
    record(document.fullscreenElement === null ? "fullscreen_exit" : "fullscreen_enter"),
  );
  window.addEventListener("pagehide", () => {
    record("pagehide");
    beacon();
  });
  setInterval(flush, FLUSH_MS);
}
