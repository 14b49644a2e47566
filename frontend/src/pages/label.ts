/**
 * Retroactive labelling: the whole rollout is fetched first (scrubbing is instant), played
 * at the protocol's speed; the participant gives a correction on the canvas
 * (`label-canvas.ts`) and the vector held while a frame is shown becomes that frame's
 * label. Labels are saved as they are given (one PUT per frame, in order, acknowledged
 * after commit); labelling a labelled frame again makes a new revision.
 */
import { api, type Schemas, type TaskOf } from "../api/client.js";
import type { AppContext } from "../context.js";
import { h, type Disposable } from "../dom.js";
import { CanvasStack, canvasSize } from "../render/canvas-stack.js";
import { LabelCanvas, type Control } from "./label-canvas.js";

type Rollout = Schemas["RolloutOut"];

interface Saved {
  u: Control;
  revision: number;
  saved: boolean;
}

export function labelPage(root: HTMLElement, t: TaskOf<"label">, ctx: AppContext): Disposable {
  const panel = h("aside", { class: "panel" }, h("h1", {}, `${t.title} — ${Math.min(t.done + 1, t.n)} of ${t.n}`), h("p", { class: "muted" }, "Loading the robot's rollout…"));
  const layout = h("div", { class: "layout" }, panel);
  root.append(layout);
  let disposed = false;
  let cleanup: () => void = () => {};
  api.rollout().then(
    (r) => {
      if (!disposed) cleanup = mount(layout, panel, r, ctx);
    },
    (err) => ctx.error(err),
  );
  return {
    dispose() {
      disposed = true;
      cleanup();
    },
  };
}

function mount(layout: HTMLElement, panel: HTMLElement, r: Rollout, ctx: AppContext): () => void {
  const steps = r.frames.length - 1; // the last frame is the outcome, not a labelled step
  const labels = new Map<number, Saved>();
  for (const l of r.labels) labels.set(l.t, { u: [l.rotation, l.extension], revision: l.revision, saved: true });
  let index = 0;
  let playing = false;
  let timer: ReturnType<typeof setInterval> | null = null;
  let saveChain: Promise<void> = Promise.resolve();
  let failed = false;

  const stack = new CanvasStack(r.scene, canvasSize(), "Rollout replay. Drag from the gripper to label; arrow keys nudge the label, Enter saves it.");
  layout.prepend(stack.el);

  const play = h("button", { type: "button", id: "play", text: "Play", "aria-keyshortcuts": "Space" });
  const back = h("button", { type: "button", text: "◀ Step", "aria-keyshortcuts": "," });
  const fwd = h("button", { type: "button", text: "Step ▶", "aria-keyshortcuts": "." });
  const scrub = h("input", { type: "range", min: 0, max: Math.max(0, steps - 1), step: 1, value: 0, id: "scrub", "aria-label": "Frame" });
  const strip = h("canvas", { class: "strip", width: 600, height: 14, "aria-hidden": "true" });
  const frameInfo = h("p", { id: "frame-info", "aria-live": "polite" });
  const count = h("p", { id: "label-count" });
  const finish = h("button", { type: "button", class: "primary", id: "finish", text: "Done with this rollout" });
  const clear = h("p", { class: "muted" }, "Drag from the gripper to show what the robot should have done here: along the arm extends or retracts, across it rotates. Hold the drag while playing to label each frame as it passes. Unlabelled frames are grey in the bar.");
  panel.replaceChildren(
    panel.firstChild ?? "",
    clear,
    h("div", { class: "transport" }, back, play, fwd),
    scrub,
    strip,
    frameInfo,
    count,
    h("div", { class: "actions" }, finish),
  );

  const labelledCount = (): number => labels.size;
  const update = (): void => {
    scrub.value = String(index);
    const l = labels.get(index);
    frameInfo.textContent = `Frame ${index + 1} of ${steps}: ${
      l === undefined ? "unlabelled" : `rotation ${l.u[0].toFixed(2)}, extension ${l.u[1].toFixed(2)}${l.saved ? "" : " (saving…)"}`
    }`;
    count.textContent = `${labelledCount()} of ${steps} frames labelled (at least ${r.required_steps} needed).`;
    finish.disabled = labelledCount() < r.required_steps || failed;
    play.textContent = playing ? "Pause" : "Play";
    const f = r.frames[index];
    if (f !== undefined) stack.show(f);
    stack.refreshOverlay();
    drawStrip();
    const host = layout.parentElement ?? layout;
    host.dataset["labelled"] = String(labelledCount());
    host.dataset["frame"] = String(index);
  };

  const drawStrip = (): void => {
    const g = strip.getContext("2d");
    if (g === null) return;
    const w = strip.width / Math.max(1, steps);
    for (let i = 0; i < steps; i++) {
      const l = labels.get(i);
      g.fillStyle = l === undefined ? "#b0b5bd" : l.saved ? "#2e7d32" : "#f9a825";
      g.fillRect(i * w, 0, Math.max(1, w - 1), strip.height);
    }
    g.fillStyle = "#111";
    g.fillRect(index * w, 0, Math.max(2, w / 3), strip.height);
  };

  const save = (i: number, u: Control): void => {
    const prev = labels.get(i);
    if (prev !== undefined && prev.u[0] === u[0] && prev.u[1] === u[1]) return;
    const revision = (prev?.revision ?? 0) + 1;
    const entry: Saved = { u, revision, saved: false };
    labels.set(i, entry);
    saveChain = saveChain.then(async () => {
      for (let attempt = 0; ; attempt++) {
        try {
          await api.putLabel(r.trajectory_id, i, {
            rotation: u[0],
            extension: u[1],
            revision,
            client_time: Date.now(),
          });
          entry.saved = true;
          update();
          return;
        } catch (err) {
          if (attempt >= 4) {
            failed = true;
            ctx.error(err);
            update();
            return;
          }
          await new Promise((res) => setTimeout(res, 250 * 2 ** attempt));
        }
      }
    });
  };

  const go = (i: number): void => {
    const next = Math.max(0, Math.min(steps - 1, i));
    const drag = canvas.drag;
    if (drag !== null && next !== index) save(index, drag); // leaving a frame while holding a label
    index = next;
    if (drag !== null) save(index, drag);
    update();
  };

  const setPlaying = (on: boolean): void => {
    playing = on;
    if (timer !== null) clearInterval(timer);
    timer = null;
    if (on) {
      if (index >= steps - 1) index = 0;
      timer = setInterval(() => {
        if (index >= steps - 1) setPlaying(false);
        else go(index + 1);
      }, 1000 / (r.rate_hz * r.playback_speed));
    }
    update();
  };

  const canvas = new LabelCanvas(stack, r, {
    frame: () => index,
    stored: (i) => labels.get(i)?.u ?? null,
    commit: (u) => {
      save(index, u);
      update();
    },
  });

  // --- transport --------------------------------------------------------------------
  play.addEventListener("click", () => setPlaying(!playing));
  back.addEventListener("click", () => {
    setPlaying(false);
    go(index - 1);
  });
  fwd.addEventListener("click", () => {
    setPlaying(false);
    go(index + 1);
  });
  scrub.addEventListener("input", () => {
    setPlaying(false);
    go(Number(scrub.value));
  });
  const keys = (e: KeyboardEvent): void => {
    if (e.target instanceof HTMLInputElement || e.target instanceof HTMLButtonElement) {
      if (e.key === " ") return;
    }
    if (e.key === " ") {
      e.preventDefault();
      setPlaying(!playing);
    } else if (e.key === ",") go(index - 1);
    else if (e.key === ".") go(index + 1);
  };
  window.addEventListener("keydown", keys);
  finish.addEventListener("click", () => {
    finish.disabled = true;
    void saveChain.then(() =>
      api.finishLabelling(r.trajectory_id).then(
        (s) => ctx.show(s),
        (err) => {
          update();
          ctx.error(err);
        },
      ),
    );
  });
  update();
  return () => {
    if (timer !== null) clearInterval(timer);
    window.removeEventListener("keydown", keys);
    stack.dispose();
  };
}
