/**
 * The dashboard's failed-jobs panel: a training or evaluation job that failed for good
 * leaves its participant on the waiting page (which tells them the experimenter knows), so
 * it is shown at the top of the study's progress and of the participant's page, with its
 * last error and a Retry button (audited, a reason required; `lfd-study jobs retry` is the
 * same from a terminal). The panel is rebuilt only when the set of failed jobs changes, so
 * a reason being typed survives the progress poll.
 */
import { button, h } from "../dom.js";
import { adminApi, type FailedJob } from "./api.js";

function lastLine(error: string | null | undefined): string {
  const lines = (error ?? "").trim().split("\n");
  return lines[lines.length - 1] ?? "";
}

export interface FailedJobsPanel {
  el: HTMLElement;
  update(jobs: FailedJob[]): void;
}

/** `onRetried` runs after a successful retry (e.g. to refresh the view). */
export function failedJobsPanel(onRetried: () => void): FailedJobsPanel {
  const el = h("div", { "data-testid": "failed-jobs" });
  // Made once: a reason typed (or a retry's answer) survives the list being rebuilt.
  const reason = h("input", { id: "retry-reason", placeholder: "reason (required, audited)", maxlength: 500, "aria-label": "reason for the retry" });
  const msg = h("p", { role: "status" });
  let key = "";
  const update = (jobs: FailedJob[]): void => {
    const next = jobs.map((f) => f.job.id).join(",");
    if (next === key) return;
    key = next;
    if (jobs.length === 0) {
      el.replaceChildren(msg);
      return;
    }
    const rows = jobs.map((f) =>
      h(
        "li",
        { "data-job": f.job.id },
        `#${f.job.id} ${f.job.kind} of ${f.participant_code ?? "—"}: failed after ${f.job.attempts} of ${f.job.max_attempts} attempts — `,
        h("code", {}, lastLine(f.job.error)),
        " ",
        button("Retry", () => {
          if (!reason.value.trim()) {
            msg.textContent = "Give a reason first.";
            return;
          }
          adminApi
            .retryJob(f.job.id, reason.value.trim())
            .then((j) => {
              msg.textContent = `job #${j.id} queued again`;
              onRetried();
            })
            .catch((e: unknown) => (msg.textContent = e instanceof Error ? e.message : String(e)));
        }, { "data-retry": f.job.id }),
      ),
    );
    el.replaceChildren(
      h(
        "section",
        { class: "warning", role: "alert" },
        h("h2", {}, "Jobs that failed for good"),
        h("p", {}, "These participants are waiting: their page says that you have been told. Fix the cause (see the worker's log), then retry."),
        h("ul", {}, ...rows),
        reason,
        msg,
      ),
    );
  };
  return { el, update };
}
