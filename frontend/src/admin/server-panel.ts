/**
 * The dashboard's Server panel: the web process's own figures, the same instruments as
 * `/metrics` (live sessions, steps per second, the teleop latencies and commit time over
 * the last minute, the job queue, memory), refreshed every two seconds while it is open.
 */
import { ApiError } from "../api/http.js";
import { h, table } from "../dom.js";
import { adminApi, type ServerMetrics } from "./api.js";

const POLL_MS = 2000;

const LATENCIES: Array<[string, string]> = [
  ["step", "Simulation step (command → frame computed)"],
  ["turnaround", "Server turnaround (command in → frame out)"],
  ["start", "Episode start → first frame"],
  ["end", "Last frame → episode end"],
  ["commit", "Group commit (all sessions' steps, one transaction)"],
  ["lane_wait_interactive", "Database queue: starts, finishes, link lookups"],
  ["lane_wait_bulk", "Database queue: group commits"],
];

function ms(value: number | null | undefined): string {
  return value === null || value === undefined ? "–" : value.toFixed(1);
}

function render(m: ServerMetrics): HTMLElement[] {
  const figures = table(
    ["live sessions", "live episodes", "steps / s", "steps stored", "memory (RSS)"],
    [[
      String(m.sessions_live),
      String(m.episodes_live),
      m.steps_per_second.toFixed(1),
      String(m.steps_stored),
      m.rss_mb === null ? "–" : `${m.rss_mb.toFixed(0)} MB`,
    ]],
    { "data-testid": "server-figures" },
  );
  const latency = table(
    ["latency (last minute)", "count", "p50 ms", "p99 ms"],
    LATENCIES.map(([key, label]) => {
      const q = m.latency[key];
      return [label, String(q?.count ?? 0), ms(q?.p50_ms), ms(q?.p99_ms)];
    }),
    { "data-testid": "server-latency" },
  );
  const jobs = table(
    ["jobs queued", "running", "done", "failed"],
    [[String(m.jobs.queued ?? 0), String(m.jobs.running ?? 0), String(m.jobs.done ?? 0), String(m.jobs.failed ?? 0)]],
    { "data-testid": "server-jobs" },
  );
  return [figures, latency, jobs];
}

/** The panel and a disposer that stops its polling. */
export function serverPanel(): { el: HTMLElement; dispose: () => void } {
  const body = h("div", { "aria-live": "off" }, h("p", { class: "muted" }, "Loading…"));
  const stamp = h("p", { class: "muted" });
  const el = h(
    "section",
    { class: "card", "aria-label": "Server" },
    h("h1", {}, "Server"),
    h("p", { class: "muted" }, "This web server's own figures, as its /metrics endpoint reports them."),
    body,
    stamp,
  );
  let stopped = false;
  let timer: number | undefined;
  const tick = (): void => {
    adminApi
      .server()
      .then((m) => {
        if (stopped) return;
        body.replaceChildren(...render(m));
        stamp.textContent = `Updated ${new Date().toLocaleTimeString()}`;
      })
      .catch((e: unknown) => {
        if (stopped) return;
        const text = e instanceof ApiError ? e.message : String(e);
        stamp.textContent = `Could not refresh: ${text}`;
      })
      .finally(() => {
        if (!stopped) timer = window.setTimeout(tick, POLL_MS);
      });
  };
  tick();
  return {
    el,
    dispose: () => {
      stopped = true;
      if (timer !== undefined) window.clearTimeout(timer);
    },
  };
}
