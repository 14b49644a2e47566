/**
 * One participant's page of the dashboard (`#/participant/<id>`): the experimenter's pause,
 * resume, withdrawal and deletion (each with an audited reason), the live view and the
 * trajectory player, then the trajectories, policies, interaction log, jobs and order history.
 */
import { button, h, table, type Disposable } from "../dom.js";
import { adminApi, exportUrls } from "./api.js";
import { ago, connectionBadge, errorText, fmtTime } from "./format.js";
import { failedJobsPanel } from "./jobs.js";
import { liveView, replayPlayer } from "./player.js";
import { interactionSection } from "./recruitment.js";

/** What a view needs of the router: navigation, and a place for its disposers (polling
 * stops when the experimenter navigates away). */
export interface ViewContext {
  go(hash: string): void;
  own(dispose: () => void): void;
}

export async function participantView(pid: number, ctx: ViewContext): Promise<HTMLElement> {
  const d = await adminApi.participant(pid);
  const p = d.progress;
  const reason = h("input", { id: "status-reason", placeholder: "reason (required, audited)", maxlength: 500 });
  const msg = h("p", { role: "status" });
  const setStatus = (status: "active" | "paused" | "withdrawn"): void => {
    if (!reason.value.trim()) {
      msg.textContent = "Give a reason first.";
      return;
    }
    if (status === "withdrawn" && !window.confirm(`Withdraw ${p.code}? Their data is kept but excluded from the analysis.`)) return;
    adminApi
      .setStatus(pid, status, reason.value.trim())
      .then(() => ctx.go(`#/participant/${pid}`))
      .catch((e: unknown) => (msg.textContent = errorText(e)));
  };
  const actions = h(
    "div",
    { class: "actions" },
    reason,
    " ",
    p.status === "paused" ? button("Resume", () => setStatus("active")) : button("Pause", () => setStatus("paused"), { disabled: p.status !== "active" }),
    " ",
    button("Withdraw", () => setStatus("withdrawn"), { disabled: p.status !== "active" && p.status !== "paused", class: "danger" }),
    msg,
  );
  if (p.status === "withdrawn") {
    const confirmCode = h("input", { id: "delete-confirm", placeholder: `type ${p.code} to confirm`, maxlength: 32 });
    actions.append(
      h(
        "p",
        {},
        "Withdrawn: their data is kept and excluded from the analysis. If they asked for deletion: ",
        confirmCode,
        " ",
        button("Delete their data", () => {
          if (!reason.value.trim()) {
            msg.textContent = "Give a reason first.";
            return;
          }
          adminApi
            .deleteData(pid, confirmCode.value, reason.value.trim())
            .then(() => ctx.go(`#/participant/${pid}`))
            .catch((e: unknown) => (msg.textContent = errorText(e)));
        }, { class: "danger" }),
      ),
    );
  }
  const live = liveView(pid);
  ctx.own(() => live.dispose());
  const replayBox = h("div", {});
  let replay: Disposable | null = null;
  ctx.own(() => replay?.dispose());
  const trajectories = table(
    ["id", "kind", "phase", "slot/attempt", "status", "success", "kept", "steps", "labels", "started", ""],
    d.trajectories.map((t) => [
      String(t.id),
      t.kind,
      t.phase_id,
      `${t.slot}/${t.attempt}`,
      t.status,
      t.success === null ? "—" : t.success ? "yes" : "no",
      t.kept ? "kept" : (t.discard_reason ?? "no"),
      String(t.steps),
      String(t.labels),
      fmtTime(t.started_at),
      button("Replay", () => {
        replay?.dispose();
        const r = replayPlayer(t.id);
        replay = r;
        replayBox.replaceChildren(r.el);
        // On a small screen the player opens below the table: bring it (and its controls) into view.
        r.el.scrollIntoView({ block: "nearest" });
      }, { "data-replay": t.id }),
    ]),
    { "data-testid": "trajectories" },
  );
  const evalMsg = h("p", { role: "status" });
  const policies = d.policies.length === 0
    ? h("p", { class: "muted" }, "No policies yet.")
    : table(
        ["id", "condition", "iteration", "demos", "preset", "evaluated", "success", "evaluation job", "", ""],
        d.policies.map((pol) => [
          String(pol.id),
          pol.condition.toUpperCase(),
          String(pol.iteration),
          String(pol.n_demos),
          pol.preset,
          `${pol.evaluations}/30`,
          pol.success_rate === null ? "—" : `${(100 * pol.success_rate).toFixed(0)}% (${pol.successes})`,
          pol.evaluation_jobs.map((j) => `#${j.id} ${j.status}`).join(", ") || "—",
          button("Re-run evaluation", () => {
            adminApi.evaluate(pol.id).then((r) => (evalMsg.textContent = `evaluation job #${r.job.id} ${r.queued ? "queued" : r.job.status}`)).catch((e: unknown) => (evalMsg.textContent = errorText(e)));
          }),
          h("a", { href: exportUrls.policy(pol.id), download: "" }, "Download"),
        ]),
        { "data-testid": "policies" },
      );
  const jobs = table(
    ["id", "kind", "status", "attempts", "progress", "error"],
    d.jobs.map((j) => [String(j.id), j.kind, j.status, `${j.attempts}/${j.max_attempts}`, j.progress ? JSON.stringify(j.progress) : "", j.error ? h("details", {}, h("summary", {}, "error"), h("pre", {}, j.error)) : ""]),
  );
  const failed = failedJobsPanel(() => ctx.go(`#/participant/${pid}`));
  failed.update(d.jobs.filter((j) => j.status === "failed").map((j) => ({ job: j, participant_code: p.code })));
  return h(
    "div",
    {},
    h("p", {}, h("a", { href: "#/studies" }, "Studies"), " / participant"),
    h("h1", {}, `Participant ${p.code}`),
    failed.el,
    table(["status", "phase", "block order", "demos kept", "last activity", "connection"], [[p.status, `${p.phase_index + 1}/${p.phases_total} ${p.phase_id ?? "done"}`, p.block_order.join(" → "), `HC ${p.demos["hc"] ?? 0} · RC ${p.demos["rc"] ?? 0}`, ago(p.last_activity_at), connectionBadge(p.connection)]]),
    actions,
    h("div", { class: "split" }, live.el, replayBox),
    h("h2", {}, "Trajectories"),
    trajectories,
    h("h2", {}, "Policies and evaluations (30 held-out states)"),
    policies,
    evalMsg,
    await interactionSection(pid),
    h("h2", {}, "Jobs"),
    jobs,
    h("h2", {}, "Order history"),
    table(["seq", "block order", "source", "reason", "assigned"], d.order_history.map((r, i) => [String(i), r.block_order.join(" → "), r.source, r.reason ?? "", fmtTime(r.assigned_at)])),
  );
}
