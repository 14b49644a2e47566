/**
 * Retroactive labelling: the whole rollout is fetched first (scrubbing is instant), played
 * at the protocol's speed; the participant drags a correction from the gripper — extension
 * along the arm, rotation across it — and the vector held while a frame is shown becomes
 * that frame's label. Labels are saved as they are given (one PUT per frame, in order,
 * acknowledged after commit); dragging again on a labelled frame makes a new revision.
 */
import { api, type Schemas, type TaskOf } from "../api/client.js";
import { h, type Page } from "../dom.js";
import type { AppContext } from "../main.js";
import {
  controlToDrag,
  dragToControl,
  forwardKinematics,
  jointsAfter,
  toCm,
  toPx,
  type Pt,
  type View,
} from "../render/geometry.js";
import { CanvasStack, canvasSize } from "./player.js";

/** A drag of this many table centimetres is a full-bound correction. */
export const FULL_SCALE_CM = 8;

type Rollout = Schemas["RolloutOut"];

interface Saved {
  u: [number, number];
  revision: number;
  saved: boolean;
}

export function labelPage(root: HTMLElement, t: TaskOf<"label">, ctx: AppContext): Page {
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
  let drag: [number, number] | null = null; // the correction being held (normalised)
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

  const save = (i: number, u: [number, number]): void => {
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

  // --- dragging ---------------------------------------------------------------------
  const frameArm = (): [number, number, number, number] | null => r.frames[index]?.arm ?? null;
  const pointerCm = (e: PointerEvent, view: View): Pt => {
    const rect = stack.overlay.getBoundingClientRect();
    const sx = stack.overlay.width / rect.width;
    return toCm(view, [(e.clientX - rect.left) * sx, (e.clientY - rect.top) * sx]);
  };
  const fromPointer = (e: PointerEvent): [number, number] | null => {
    const arm = frameArm();
    if (arm === null || stack.view === null) return null;
    const p = pointerCm(e, stack.view);
    return dragToControl([p[0] - arm[2], p[1] - arm[3]], arm[0], FULL_SCALE_CM);
  };
  const ov = stack.overlay;
  ov.addEventListener("pointerdown", (e) => {
    ov.setPointerCapture(e.pointerId);
    drag = fromPointer(e);
    stack.refreshOverlay();
  });
  ov.addEventListener("pointermove", (e) => {
    if (drag === null) return;
    drag = fromPointer(e) ?? drag;
    stack.refreshOverlay();
  });
  const release = (e: PointerEvent): void => {
    if (drag === null) return;
    drag = fromPointer(e) ?? drag;
    save(index, drag);
    drag = null;
    update();
  };
  ov.addEventListener("pointerup", release);
  ov.addEventListener("pointercancel", () => {
    drag = null;
    stack.refreshOverlay();
  });

  // Keyboard labelling: arrows nudge the label of the shown frame, Enter saves it.
  let keyLabel: [number, number] | null = null;
  ov.addEventListener("keydown", (e) => {
    const arm = frameArm();
    if (arm === null) return;
    const base = keyLabel ?? labels.get(index)?.u ?? [0, 0];
    const d = 0.25;
    const map: Record<string, [number, number]> = {
      ArrowLeft: [d, 0],
      ArrowRight: [-d, 0],
      ArrowUp: [0, d],
      ArrowDown: [0, -d],
    };
    const delta = map[e.key];
    if (delta !== undefined) {
      keyLabel = [Math.max(-1, Math.min(1, base[0] + delta[0])), Math.max(-1, Math.min(1, base[1] + delta[1]))];
      e.preventDefault();
      stack.refreshOverlay();
    } else if (e.key === "Enter" && keyLabel !== null) {
      save(index, keyLabel);
      keyLabel = null;
      e.preventDefault();
      update();
    }
  });

  stack.overlayPainter = (g, view) => {
    const arm = frameArm();
    if (arm === null) return;
    const shown = drag ?? keyLabel ?? labels.get(index)?.u ?? null;
    const tip: Pt = [arm[2], arm[3]];
    const tipPx = toPx(view, tip);
    if (r.show_executed) {
      const ex = r.executed[index];
      if (ex !== undefined) arrow(g, tipPx, toPx(view, add(tip, controlToDrag(ex, arm[0], FULL_SCALE_CM))), "rgba(80,80,90,0.55)", 2);
    }
    if (shown === null) {
      g.fillStyle = "rgba(0,0,0,0.55)";
      g.font = `${Math.round(view.size / 40)}px system-ui, sans-serif`;
      g.fillText("unlabelled", 10, view.size / 40 + 8);
      return;
    }
    // The virtual overlay: where this correction would put the gripper after one step.
    const [rot, ext] = jointsAfter(arm[0], arm[1], shown, r.bounds);
    const ghost = forwardKinematics(r.scene.arm_base, rot, ext);
    // Drawn as an outline: one step moves the gripper about a centimetre, so a solid ghost
    // would hide the real arm underneath it.
    const base = toPx(view, r.scene.arm_base);
    const ghostPx = toPx(view, ghost);
    g.save();
    g.setLineDash([6, 4]);
    g.strokeStyle = "rgba(13,71,161,0.8)";
    g.lineWidth = 1.5;
    g.beginPath();
    g.moveTo(base[0], base[1]);
    g.lineTo(ghostPx[0], ghostPx[1]);
    g.stroke();
    g.setLineDash([]);
    g.lineWidth = 2;
    g.beginPath();
    g.arc(ghostPx[0], ghostPx[1], Math.max(r.scene.gripper_radius * view.scale, 3) + 2, 0, 2 * Math.PI);
    g.stroke();
    g.restore();
    const active = drag !== null || keyLabel !== null;
    arrow(g, tipPx, toPx(view, add(tip, controlToDrag(shown, arm[0], FULL_SCALE_CM))), active ? "#f57c00" : "#1565c0", 4);
    // The bound: a full-scale correction lies on this square (each component clamped).
    g.strokeStyle = "rgba(21,101,192,0.35)";
    g.lineWidth = 1;
    g.beginPath();
    const corners: Array<[number, number]> = [
      [1, 1],
      [-1, 1],
      [-1, -1],
      [1, -1],
    ];
    corners.forEach((c, i) => {
      const p = toPx(view, add(tip, controlToDrag(c, arm[0], FULL_SCALE_CM)));
      if (i === 0) g.moveTo(p[0], p[1]);
      else g.lineTo(p[0], p[1]);
    });
    g.closePath();
    g.stroke();
  };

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

function add(a: Pt, b: Pt): Pt {
  return [a[0] + b[0], a[1] + b[1]];
}

function arrow(g: CanvasRenderingContext2D, from: Pt, to: Pt, color: string, width: number): void {
  const dx = to[0] - from[0];
  const dy = to[1] - from[1];
  const len = Math.hypot(dx, dy);
  g.strokeStyle = color;
  g.fillStyle = color;
  g.lineWidth = width;
  g.lineCap = "round";
  g.beginPath();
  g.moveTo(from[0], from[1]);
  g.lineTo(to[0], to[1]);
  g.stroke();
  if (len < 4) return;
  const ux = dx / len;
  const uy = dy / len;
  const s = 4 + width * 2;
  g.beginPath();
  g.moveTo(to[0], to[1]);
  g.lineTo(to[0] - ux * s - uy * s * 0.6, to[1] - uy * s + ux * s * 0.6);
  g.lineTo(to[0] - ux * s + uy * s * 0.6, to[1] - uy * s - ux * s * 0.6);
  g.closePath();
  g.fill();
}
