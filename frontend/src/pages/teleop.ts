/**
 * Teleoperation: the pile drawn at once (the participant can look at it before Begin), a
 * device check before the first demo (`device-check.ts`), then the episode over the
 * WebSocket (`teleop-episode.ts`), then the outcome and, where the protocol allows, a redo
 * (or the reason there is none).
 */
import { api, type TaskOf } from "../api/client.js";
import type { AppContext } from "../context.js";
import { h, type Disposable } from "../dom.js";
import { KeyboardSource, type InputSource } from "../input/source.js";
import { deviceCheck, environmentCheck, loadPref, savedSource } from "./device-check.js";
import { runEpisode, TeleopCanvas } from "./teleop-episode.js";

export function teleopPage(root: HTMLElement, t: TaskOf<"teleop"> | TaskOf<"review">, ctx: AppContext): Disposable {
  const panel = h("aside", { class: "panel" });
  const layout = h("div", { class: "layout" }, panel);
  root.append(layout);
  const heading = h("h1", {}, `${t.title} — ${Math.min(t.done + 1, t.n)} of ${t.n}`);
  const outcome = (success: boolean, canRedo: boolean, trajectoryId: number): void => {
    root.dataset["outcome"] = success ? "success" : "fail"; // main.ts leaves it on screen
    showOutcome(panel, heading, { success, canRedo, trajectoryId, phaseIndex: t.phase_index, redoRule: redoRule(t, success) }, ctx);
  };

  if (t.kind === "review") {
    outcome(t.success, t.can_redo, t.trajectory_id);
    return { dispose() {} };
  }

  const keyboard = new KeyboardSource(window);
  const canvas = new TeleopCanvas(layout);
  let disposed = false;
  api.teleopPreview().then(
    (p) => {
      // The episode's own first frame replaces this one when it starts.
      if (disposed || canvas.started()) return;
      canvas.setScene(p.scene);
      canvas.showFrame(p.frame);
      root.dataset["preview"] = "1";
    },
    () => {}, // no preview (the phase moved on): the episode shows the scene at Begin
  );
  const pref = loadPref();
  let stop: () => void = () => {};
  const episode = (source: InputSource): void => {
    stop();
    stop = runEpisode({ root, panel, heading, task: t, ctx, source, canvas, changeController: check, ended: outcome });
  };
  const check = (): void => {
    stop();
    stop = deviceCheck(panel, heading, pref, keyboard, episode);
  };
  // The check runs before the first demo of every browser tab (a reload keeps its choice).
  const saved = savedSource(pref, keyboard);
  if (saved !== null) episode(saved);
  else if (t.needs_device_check) stop = environmentCheck(panel, heading, t.device_check, check);
  else check();

  return {
    dispose() {
      disposed = true;
      stop();
      canvas.dispose();
      keyboard.dispose();
    },
  };
}

interface Outcome {
  success: boolean;
  canRedo: boolean;
  trajectoryId: number;
  phaseIndex: number;
  /** Why there is no redo, when there is none (shown beside "Continue"). */
  redoRule: string;
}

/** The reason only "Continue" is offered, in the participant's words. */
function redoRule(t: TaskOf<"teleop"> | TaskOf<"review">, success: boolean): string {
  if (success) return "";
  if (t.kind === "teleop" && !t.allow_redo) return "This part keeps every demonstration as it is, so there is no redo.";
  if (t.kind === "teleop")
    return `Each demonstration can be tried at most ${t.max_attempts} time${t.max_attempts === 1 ? "" : "s"}; this was the last try, so it is kept as it is.`;
  return "The tries allowed for this demonstration are used up, so it is kept as it is.";
}

/** The episode's result; with a redo allowed, the participant decides to redo or keep it. */
function showOutcome(panel: HTMLElement, heading: HTMLElement, o: Outcome, ctx: AppContext): void {
  const result = h(
    "p",
    { class: o.success ? "result ok" : "result fail", role: "status", id: "outcome" },
    o.success ? "Success: an object is singulated." : "Not singulated this time.",
  );
  const buttons: HTMLButtonElement[] = [];
  const decide = (redo: boolean): void => {
    buttons.forEach((b) => (b.disabled = true));
    api.teleopDecision({ phase_index: o.phaseIndex, trajectory_id: o.trajectoryId, redo }).then(
      (s) => ctx.show(s),
      (err) => {
        buttons.forEach((b) => (b.disabled = false));
        ctx.error(err);
      },
    );
  };
  if (o.canRedo) {
    const redo = h("button", { type: "button", class: "primary", text: "Redo this demonstration" });
    const keep = h("button", { type: "button", text: "Keep it and continue" });
    buttons.push(redo, keep);
    redo.addEventListener("click", () => decide(true));
    keep.addEventListener("click", () => decide(false));
  } else {
    const next = h("button", { type: "button", class: "primary", text: "Continue" });
    buttons.push(next);
    next.addEventListener("click", () => void ctx.refresh());
  }
  const why = !o.canRedo && o.redoRule !== "" ? h("p", { class: "muted", id: "redo-rule" }, o.redoRule) : null;
  panel.replaceChildren(heading, result, ...(why === null ? [] : [why]), h("div", { class: "actions" }, ...buttons));
  buttons[0]?.focus();
}
