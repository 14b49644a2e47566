import { api, type TaskOf } from "../api/client.js";
import { h, type Disposable } from "../dom.js";
import type { AppContext } from "../context.js";

/**
 * Real training progress, polled; the page changes by itself once the server moves on. In
 * the participant's words (how far, not the training loss), and announced to a screen
 * reader at each quarter, not at every poll. When a job failed for good the server's reason
 * says that the experimenter has been told (their dashboard shows it with a Retry button),
 * and the page keeps polling: it moves on by itself once the retried job finishes.
 */
export function waitingPage(root: HTMLElement, t: TaskOf<"waiting">, ctx: AppContext): Disposable {
  const list = h("div", { class: "jobs" });
  const announce = h("p", { class: "visually-hidden", "aria-live": "polite", id: "waiting-status" });
  const reason = h("p", { id: "waiting-reason" });
  let lastSaid = "";
  const render = (task: TaskOf<"waiting">): void => {
    reason.textContent = task.reason;
    reason.className = task.job_failed ? "notice warning" : "";
    reason.setAttribute("role", task.job_failed ? "alert" : "status");
    const first = task.jobs[0];
    const quarter = first === undefined ? -1 : Math.floor(Math.max(0, Math.min(1, first.fraction)) * 4);
    const learning = first === undefined ? "Waiting to start." : `The robot is learning: ${quarter * 25}% done.`;
    const said = task.job_failed ? "Learning stopped; the experimenter has been told." : learning;
    if (said !== lastSaid) announce.textContent = lastSaid = said;
    list.replaceChildren(
      ...(task.jobs.length === 0
        ? [h("p", { class: "muted" }, "Queued…")]
        : task.jobs.map((j) => {
            const pct = Math.round(Math.max(0, Math.min(1, j.fraction)) * 100);
            const detail = j.epoch !== null && j.epoch !== undefined && j.epochs ? `practice round ${j.epoch} of ${j.epochs}` : "";
            return h(
              "div",
              { class: "job" },
              h("progress", { max: 100, value: pct, "aria-label": "training progress" }),
              h("span", {}, `${j.message} ${pct}%${detail ? ` — ${detail}` : ""}`),
            );
          })),
    );
  };
  root.append(
    h("section", { class: "card" }, h("h1", {}, t.title || "Please wait"), reason, list, announce),
  );
  render(t);
  let stopped = false;
  const poll = async (): Promise<void> => {
    while (!stopped) {
      await new Promise((r) => setTimeout(r, 1000));
      if (stopped) return;
      try {
        const s = await api.state();
        if (s.task.kind === "waiting") render(s.task);
        else {
          ctx.show(s);
          return;
        }
      } catch {
        /* keep polling: the server may be restarting */
      }
    }
  };
  void poll();
  return { dispose: () => (stopped = true) };
}
