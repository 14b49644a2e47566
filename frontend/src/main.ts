/**
 * The participant app. The server owns the participant's place: on every load (a refresh,
 * a reopened tab, any URL under /app/) the app asks `/api/participant/state` and renders
 * exactly that page; every action returns the next state. A page the browser brings back
 * (Back/Forward from its cache, a tab shown or focused again) asks again, and is replaced
 * only if the server's step moved on meanwhile (so a running demonstration is left alone).
 */
import "./style.css";
import { api, ApiError, type ParticipantState } from "./api/client.js";
import type { AppContext } from "./context.js";
import { h, type Disposable } from "./dom.js";
import { consentPage, instructionsPage, stoppedPage } from "./pages/simple.js";
import { questionnairePage } from "./pages/questionnaire.js";
import { waitingPage } from "./pages/waiting.js";
import { watchPage } from "./pages/watch.js";
import { teleopPage } from "./pages/teleop.js";
import { labelPage } from "./pages/label.js";
import { intervenePage } from "./pages/intervene.js";
import { quizPage } from "./pages/quiz.js";
import { completionPage } from "./pages/completion.js";
import { withdrawControl } from "./pages/withdraw.js";
import { startInteractionLog } from "./net/interaction-log.js";
import { StatusEvents } from "./net/status-events.js";

const root = document.getElementById("app") as HTMLElement;
const progress = document.getElementById("progress") as HTMLElement;
let current: Disposable | null = null;
let currentKey = "";
let renders = 0;
let code = "";
/** The participant's phase on screen (-1: none yet, or the protocol is over). */
let phaseIndex = -1;

const NOUNS: Partial<Record<ParticipantState["task"]["kind"], string>> = {
  teleop: "demonstration",
  review: "demonstration",
  label: "rollout",
  watch_robot: "robot run",
};

/** "part 7 of 12 · demonstration 12 of 40": the phase, and the place within a long one. */
function whereIn(s: ParticipantState): string {
  const part = `part ${s.phase_index + 1} of ${s.n_phases}`;
  const t = s.task;
  const noun = NOUNS[t.kind];
  if (noun === undefined || !("n" in t) || !("done" in t) || t.n <= 1) return part;
  return `${part} · ${noun} ${Math.min(t.done + 1, t.n)} of ${t.n}`;
}

function keyOf(s: ParticipantState): string {
  const t = s.task;
  return JSON.stringify([t.kind, t.phase_index, "slot" in t ? t.slot : null, "done" in t ? t.done : null, "trajectory_id" in t ? t.trajectory_id : null]);
}

const ctx: AppContext = {
  show(state) {
    const key = keyOf(state);
    code = state.code;
    // Waiting screens update in place; anything else is a new page.
    if (key === currentKey && state.task.kind === "waiting" && current !== null) return;
    current?.dispose();
    currentKey = key;
    root.replaceChildren();
    // Pages publish their state as data attributes (tests read them); start each page clean.
    for (const k of Object.keys(root.dataset)) delete root.dataset[k];
    const t = state.task;
    const over = t.kind === "done" || (t.kind === "stopped" && t.reason !== "paused");
    phaseIndex = over ? -1 : state.phase_index;
    withdraw.hidden = over;
    progress.textContent = t.kind === "done" ? `Participant ${state.code}` : `Participant ${state.code} · ${whereIn(state)}`;
    document.title = `${t.title || "Teach the robot"} — lfd-study`;
    switch (t.kind) {
      case "consent":
        current = consentPage(root, t, ctx);
        break;
      case "instructions":
        current = instructionsPage(root, t, ctx);
        break;
      case "watch_robot":
        current = watchPage(root, t, ctx);
        break;
      case "teleop":
      case "review":
        current = teleopPage(root, t, ctx);
        break;
      case "label":
        current = labelPage(root, t, ctx);
        break;
      case "intervene":
        current = intervenePage(root, t, ctx);
        break;
      case "questionnaire":
        current = questionnairePage(root, t, ctx);
        break;
      case "waiting":
        current = waitingPage(root, t, ctx);
        break;
      case "quiz":
        current = quizPage(root, t, ctx);
        break;
      case "stopped":
        current = t.reason === "paused" ? stoppedPage(root, t, ctx) : completionPage(root, t);
        break;
      case "done":
        current = completionPage(root, t);
        break;
    }
    root.dataset["page"] = t.kind;
    renders += 1;
    root.dataset["render"] = String(renders);
    root.focus({ preventScroll: true });
  },
  async refresh() {
    try {
      ctx.show(await api.state());
    } catch (err) {
      ctx.error(err);
    }
  },
  participant: () => code,
  paused: () => events.status === "paused",
  whenActive: () => events.whenActive(),
  error(err) {
    const message =
      err instanceof ApiError
        ? err.status === 401
          ? "Please open your participant link again to continue."
          : err.message
        : "The connection to the study server failed. Please try again.";
    let box = document.getElementById("error");
    if (box === null) {
      box = h("div", { id: "error", class: "error", role: "alert" });
      document.body.prepend(box);
    }
    box.replaceChildren(
      h("span", {}, message),
      h("button", { type: "button", class: "link", text: "Dismiss" }),
    );
    box.querySelector("button")?.addEventListener("click", () => box?.remove());
    if (err instanceof ApiError && err.status === 409) void ctx.refresh();
  },
};

/**
 * Re-render only if the server's current step differs from the page shown. A focus or a
 * tab shown again leaves a running demonstration and its outcome on screen (the server may
 * have moved on, but the participant has not read it yet: "Continue" moves on); a page
 * restored from the back/forward cache is always brought up to date.
 */
async function resync(restored: boolean): Promise<void> {
  // A running episode is kept in step by its socket (its end message brings the outcome,
  // even when the server has already moved on); an outcome waits for "Continue".
  const busy = (): boolean => root.dataset["outcome"] !== undefined || root.dataset["episode"] !== undefined;
  if (!restored && busy()) return;
  const before = renders;
  try {
    const s = await api.state();
    // A page rendered meanwhile (an action's answer) is newer than this reading; an
    // episode begun (or ended) while the answer was on its way is left to its socket.
    if (renders === before && keyOf(s) !== currentKey && (restored || !busy())) ctx.show(s);
  } catch (err) {
    ctx.error(err);
  }
}

window.addEventListener("pageshow", (e) => {
  // A fresh load runs refresh() below; a page restored from the back/forward cache kept
  // its old DOM and must ask where the participant is now.
  if (e.persisted) {
    document.body.dataset["restored"] = String(Number(document.body.dataset["restored"] ?? 0) + 1);
    void resync(true);
  }
});
window.addEventListener("focus", () => void resync(false));
document.addEventListener("visibilitychange", () => {
  if (document.visibilityState === "visible") void resync(false);
});

const withdraw = withdrawControl(document.querySelector(".topbar") as HTMLElement, ctx);
withdraw.hidden = true;
startInteractionLog(() => {
  const episode = Number(root.dataset["episode"]);
  return { phase_index: phaseIndex, trajectory_id: Number.isInteger(episode) && episode > 0 ? episode : null };
});

/**
 * The experimenter's pause covers whatever page is open (its state kept: a label being
 * saved is sent once the study goes on) and takes no input until they resume; a withdrawal
 * shows where the participant is now. The teleop page also hears both over its socket.
 */
const events = new StatusEvents((s) => {
  document.getElementById("paused-overlay")?.remove();
  root.inert = false;
  if (s.status === "paused") {
    document.body.dataset["paused"] = "1";
    if (root.dataset["page"] === "stopped") return; // the page itself says so
    const box = h(
      "div",
      { id: "paused-overlay", class: "overlay", role: "alertdialog", "aria-modal": "true", "aria-labelledby": "paused-title" },
      h("div", { class: "card" }, h("h1", { id: "paused-title" }, "Paused"), h("p", {}, s.message)),
    );
    document.body.append(box);
    root.inert = true;
  } else {
    delete document.body.dataset["paused"];
    if (s.status === "withdrawn") void ctx.refresh();
    else void resync(true);
  }
});

void ctx.refresh().then(() => events.start());
