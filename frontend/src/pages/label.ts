/**
 * Retroactive labelling: the whole rollout is fetched first (scrubbing is instant), played
 * at the protocol's speed; the participant gives a correction on the canvas
 * (`label-canvas.ts`) and the vector held while a frame is shown becomes that frame's
 * label. Labels are saved as they are given (one PUT per frame, in order, acknowledged
 * after commit); labelling a labelled frame again makes a new revision.
 */
import { api, ApiError, type Schemas, type TaskOf } from "../api/client.js";
import type { AppContext } from "../context.js";
import { h, type Disposable } from "../dom.js";
import { CanvasStack, canvasSize } from "../render/canvas-stack.js";
import { LabelCanvas, type Control } from "./label-canvas.js";

type Rollout = Schemas["LabellingReplayOut"];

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
  const position = framePosition(r.trajectory_id);
  let index = Math.max(0, Math.min(steps - 1, position.load()));
  /** When each frame was last put on screen: a label says how long after it was given. */
  const shownAt = new Map<number, number>([[index, performance.now()]]);
  let playing = false;
  let timer: ReturnType<typeof setInterval> | null = null;
  let saveChain: Promise<void> = Promise.resolve();
  let failed = false;

  const stack = new CanvasStack(r.scene, canvasSize(), "Rollout replay. Drag from the gripper to label. Keys: arrows nudge the label, Enter saves it, H holds it while the replay plays.");
  layout.prepend(stack.el);

  const play = h("button", { type: "button", id: "play", text: "Play", "aria-keyshortcuts": "Space" });
  const back = h("button", { type: "button", text: "◀ Step", "aria-keyshortcuts": "," });
  const fwd = h("button", { type: "button", text: "Step ▶", "aria-keyshortcuts": "." });
  const scrub = h("input", { type: "range", min: 0, max: Math.max(0, steps - 1), step: 1, value: index, id: "scrub", "aria-label": "Frame" });
  // The bar's cue is not colour alone: unlabelled frames are short, labelled ones full
  // height, saving ones hatched; its summary is text for screen readers.
  const strip = h("canvas", { class: "strip", width: 600, height: 14, role: "img", id: "strip" });
  const frameInfo = h("p", { id: "frame-info", "aria-live": "polite" });
  const count = h("p", { id: "label-count" });
  const finish = h("button", { type: "button", class: "primary", id: "finish", text: "Done with this rollout" });
  const clear = h("p", { class: "muted" }, "Drag from the gripper to show what the robot should have done here: along the arm extends or retracts, across it rotates. Hold the drag while playing to label each frame as it passes. In the bar, unlabelled frames are short grey marks, labelled frames full green bars.");
  const keyHint = h(
    "p",
    { class: "muted keys", id: "label-keys" },
    "Keys: Space plays or pauses, , and . step one frame, Home and End jump. On the picture: arrow keys nudge the label, Enter saves it, H holds it on every frame while the replay plays (H again releases).",
  );
  const legend = h(
    "ul",
    { class: "legend", id: "label-legend" },
    r.show_executed ? h("li", {}, h("span", { class: "swatch grey-arrow", "aria-hidden": "true" }), "grey arrow: what the robot did") : null,
    h("li", {}, h("span", { class: "swatch blue-arrow", "aria-hidden": "true" }), "blue arrow: your label (orange while you change it)"),
    h("li", {}, h("span", { class: "swatch dashed", "aria-hidden": "true" }), "dashed circle: where your label moves the gripper"),
    h("li", {}, h("span", { class: "swatch box", "aria-hidden": "true" }), "faint box: the largest correction allowed"),
  );
  // The controls first, the help after them: on a small screen every control stays in view.
  panel.replaceChildren(
    panel.firstChild ?? "",
    h("div", { class: "transport" }, back, play, fwd),
    scrub,
    strip,
    frameInfo,
    count,
    h("div", { class: "actions" }, finish),
    clear,
    legend,
    keyHint,
  );

  const labelledCount = (): number => labels.size;
  const update = (): void => {
    scrub.value = String(index);
    const l = labels.get(index);
    frameInfo.textContent = `Frame ${index + 1} of ${steps}: ${
      l === undefined ? "unlabelled" : `rotation ${l.u[0].toFixed(2)}, extension ${l.u[1].toFixed(2)}${l.saved ? "" : " (saving…)"}`
    }${canvas.holding() ? " · label held (H releases)" : ""}`;
    count.textContent = `${labelledCount()} of ${steps} frames labelled (at least ${r.required_steps} needed).`;
    finish.disabled = labelledCount() < r.required_steps || failed;
    play.textContent = playing ? "Pause" : "Play";
    // Announced when the participant moves to a frame, not ten times a second while playing.
    frameInfo.setAttribute("aria-live", playing ? "off" : "polite");
    const f = r.frames[index];
    if (f !== undefined) stack.show(f);
    stack.refreshOverlay();
    drawStrip();
    position.save(index);
    const host = layout.parentElement ?? layout;
    host.dataset["labelled"] = String(labelledCount());
    host.dataset["frame"] = String(index);
  };

  const drawStrip = (): void => {
    const g = strip.getContext("2d");
    if (g === null) return;
    const w = strip.width / Math.max(1, steps);
    const hgt = strip.height;
    g.clearRect(0, 0, strip.width, hgt);
    let saving = 0;
    for (let i = 0; i < steps; i++) {
      const l = labels.get(i);
      if (l === undefined) {
        // Unlabelled: a short mark at the bottom (shape, not only colour, tells them apart).
        g.fillStyle = "#767c85";
        g.fillRect(i * w, hgt - 4, Math.max(1, w - 1), 4);
      } else {
        g.fillStyle = l.saved ? "#2e7d32" : "#8a5a00";
        g.fillRect(i * w, 0, Math.max(1, w - 1), hgt);
        if (!l.saved) saving += 1;
      }
    }
    g.fillStyle = "#111";
    g.fillRect(index * w, 0, Math.max(2, w / 3), hgt);
    strip.setAttribute(
      "aria-label",
      `Frames: ${labels.size} of ${steps} labelled${saving > 0 ? `, ${saving} saving` : ""}; ${unlabelledRanges()}`,
    );
  };

  /** The unlabelled frames as ranges ("unlabelled: 3-7, 9"), what the bar shows in grey. */
  const unlabelledRanges = (): string => {
    const parts: string[] = [];
    let start = -1;
    for (let i = 0; i <= steps; i++) {
      const free = i < steps && !labels.has(i);
      if (free && start < 0) start = i;
      if (!free && start >= 0) {
        parts.push(start === i - 1 ? `${start + 1}` : `${start + 1}-${i}`);
        start = -1;
      }
    }
    return parts.length === 0 ? "every frame labelled" : `unlabelled: ${parts.slice(0, 8).join(", ")}${parts.length > 8 ? ", …" : ""}`;
  };

  const save = (i: number, u: Control): void => {
    if (ctx.paused()) return; // no input while the experimenter holds the study
    const prev = labels.get(i);
    if (prev !== undefined && prev.u[0] === u[0] && prev.u[1] === u[1]) return;
    const revision = (prev?.revision ?? 0) + 1;
    const shown = shownAt.get(i);
    const delay = shown === undefined ? null : Math.max(0, performance.now() - shown);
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
            frame_delay_ms: delay,
          });
          entry.saved = true;
          update();
          return;
        } catch (err) {
          if (err instanceof ApiError && err.status === 409 && (await pausedNow(ctx))) {
            // Refused because the experimenter paused meanwhile: nothing is lost, it is
            // sent again once they resume (the pause does not count as a failed try).
            await ctx.whenActive();
            attempt -= 1;
            continue;
          }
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
    const drag = canvas.held();
    if (drag !== null && next !== index) save(index, drag); // leaving a frame while holding a label
    if (next !== index) shownAt.set(next, performance.now());
    index = next;
    if (drag !== null) save(index, drag);
    update();
  };

  const setPlaying = (on: boolean, fromStart = true): void => {
    playing = on;
    if (timer !== null) clearInterval(timer);
    timer = null;
    if (on) {
      if (fromStart && index >= steps - 1) {
        index = 0;
        shownAt.set(0, performance.now());
      }
      timer = setInterval(() => {
        if (index >= steps - 1 || ctx.paused()) setPlaying(false);
        else go(index + 1);
      }, 1000 / (r.rate_hz * r.playback_speed));
    }
    update();
  };

  const canvas = new LabelCanvas(stack, r, {
    frame: () => index,
    stored: (i) => labels.get(i)?.u ?? null,
    commit: (u) => {
      if (u !== null) save(index, u);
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
  // The bar jumps to the frame it is moved to (click, drag, arrow keys), playing or not:
  // read the value before anything redraws the bar with the old frame.
  scrub.addEventListener("input", () => {
    const target = Number(scrub.value);
    go(target);
    if (playing) setPlaying(true, false); // the replay goes on from the chosen frame
  });
  const keys = (e: KeyboardEvent): void => {
    if (ctx.paused()) return; // the page behind the pause takes no keys either
    if (e.target instanceof HTMLInputElement || e.target instanceof HTMLButtonElement) {
      if (e.key === " ") return;
    }
    if (e.key === " ") {
      e.preventDefault();
      setPlaying(!playing);
    } else if (e.key === ",") go(index - 1);
    else if (e.key === ".") go(index + 1);
    else if (e.target === scrub) return; // the range input handles its own Home/End
    else if (e.key === "Home") go(0);
    else if (e.key === "End") go(steps - 1);
  };
  window.addEventListener("keydown", keys);
  finish.addEventListener("click", () => {
    finish.disabled = true;
    void saveChain.then(() =>
      api.finishLabelling(r.trajectory_id).then(
        (s) => {
          position.clear();
          ctx.show(s);
        },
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

/**
 * Where the participant was in a rollout, kept per trajectory in the tab's session storage
 * so that a reload returns to that frame (the labels themselves are on the server).
 */
function framePosition(trajectoryId: number): { load(): number; save(i: number): void; clear(): void } {
  const key = `lfd.label.frame.${trajectoryId}`;
  const store = ((): Storage | null => {
    try {
      return window.sessionStorage;
    } catch {
      return null; // storage disabled: a reload starts at frame 1, as before
    }
  })();
  return {
    load: () => {
      const v = Number(store?.getItem(key) ?? "0");
      return Number.isInteger(v) && v >= 0 ? v : 0;
    },
    save: (i) => store?.setItem(key, String(i)),
    clear: () => store?.removeItem(key),
  };
}

/** Whether the server says the participant is paused now (a 409 may be the pause, pushed a
 * moment later than the refusal). */
async function pausedNow(ctx: AppContext): Promise<boolean> {
  if (ctx.paused()) return true;
  try {
    const s = await api.state();
    return s.task.kind === "stopped"; // paused (a withdrawal replaces this page anyway)
  } catch {
    return false;
  }
}
