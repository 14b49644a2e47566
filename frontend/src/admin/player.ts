/**
 * Trajectories on a canvas, drawn by the participant app's own renderer (`render/scene.ts`)
 * so the dashboard shows exactly what the participant saw. Two uses: a replay of a stored
 * trajectory (play/pause, scrub, the control and label of each step drawn as arrows), and
 * the read-only live view, which polls the committed steps of an open trajectory.
 */
import { h, type Disposable } from "../dom.js";
import type { SceneSpec } from "../protocol/teleop.js";
import { drawControl } from "../render/arrows.js";
import { throttleRAF } from "../render/raf.js";
import { drawScene, fitCanvas } from "../render/scene.js";
import { adminApi, type ReplayFrame } from "./api.js";

/** The player's canvas: 360 px, less on a short window (800×600: the controls stay in view). */
const CANVAS_PX = Math.max(220, Math.min(360, window.innerHeight - 260));

/** Every mark the player draws, named (the same colours as `drawFrame`). */
function playerLegend(): HTMLElement {
  return h(
    "ul",
    { class: "legend", "data-testid": "replay-legend" },
    h("li", {}, h("span", { class: "sw hc", "aria-hidden": "true" }), " dark blue arrow: the control executed at this step (the participant's command, or the robot's)"),
    h("li", {}, h("span", { class: "sw rc", "aria-hidden": "true" }), " teal arrow: the participant's retroactive label for this step"),
    h("li", {}, h("span", { class: "sw obj", "aria-hidden": "true" }), " red shapes: the objects; a green circle marks one singulated (10 cm from every other)"),
    h("li", {}, h("span", { class: "sw arm", "aria-hidden": "true" }), " grey bar and dark disc: the arm and its gripper"),
  );
}

function drawFrame(canvas: HTMLCanvasElement, scene: SceneSpec, frame: ReplayFrame): void {
  const ctx = canvas.getContext("2d");
  if (ctx === null) return;
  const view = fitCanvas(canvas, CANVAS_PX, scene);
  drawScene(ctx, view, scene, { arm: frame.arm, bodies: frame.bodies });
  if (frame.u !== null) drawControl(ctx, view, frame.arm, frame.u, { color: "#1f3b73", width: 3 });
  if (frame.label !== null) drawControl(ctx, view, frame.arm, frame.label, { color: "#1a9c8f", width: 3 });
}

/** A stored trajectory, replayed at its control rate. */
export function replayPlayer(trajectoryId: number): { el: HTMLElement } & Disposable {
  const canvas = h("canvas", { class: "scene", "aria-label": `trajectory ${trajectoryId}` });
  const info = h("p", { class: "muted", "data-testid": "replay-info" }, "Loading…");
  const scrub = h("input", { type: "range", min: 0, max: 0, value: 0, "aria-label": "step" });
  const play = h("button", { type: "button" }, "Play");
  const el = h(
    "section",
    { class: "player", "data-testid": "replay" },
    h("h3", {}, `Trajectory ${trajectoryId}`),
    canvas,
    h("div", { class: "controls" }, play, scrub),
    info,
    playerLegend(),
  );
  let frames: ReplayFrame[] = [];
  let scene: SceneSpec | null = null;
  let timer: number | null = null;
  let hz = 10;
  const show = throttleRAF((i: number) => {
    const f = frames[i];
    if (scene === null || f === undefined) return;
    drawFrame(canvas, scene, f);
    const u = f.u ? `u = (${f.u[0].toFixed(2)}, ${f.u[1].toFixed(2)})` : "";
    const lab = f.label ? ` label = (${f.label[0].toFixed(2)}, ${f.label[1].toFixed(2)})` : "";
    info.textContent = `t = ${f.t} / ${frames.length - 1} ${u}${lab}${f.success ? " — singulated" : ""}`;
  });
  const stop = (): void => {
    if (timer !== null) clearInterval(timer);
    timer = null;
    play.textContent = "Play";
  };
  play.addEventListener("click", () => {
    if (timer !== null) return stop();
    play.textContent = "Pause";
    timer = window.setInterval(() => {
      const next = Number(scrub.value) + 1;
      if (next >= frames.length) return stop();
      scrub.value = String(next);
      show(next);
    }, 1000 / hz);
  });
  scrub.addEventListener("input", () => show(Number(scrub.value)));
  adminApi
    .replay(trajectoryId)
    .then((r) => {
      frames = r.frames;
      scene = r.scene;
      hz = r.control_hz;
      scrub.max = String(Math.max(0, frames.length - 1));
      if (frames.length === 0) info.textContent = "No steps recorded.";
      else show(0);
    })
    .catch((e: unknown) => {
      info.textContent = e instanceof Error ? e.message : String(e);
    });
  return { el, dispose: () => { stop(); show.cancel(); } };
}

/** The read-only live view: the participant's open trajectory as it is committed. */
export function liveView(participantId: number, pollMs = 400): { el: HTMLElement } & Disposable {
  const canvas = h("canvas", { class: "scene", "aria-label": "live view" });
  const info = h("p", { class: "muted", "data-testid": "live-info", "aria-live": "polite" }, "Waiting for a trajectory…");
  const el = h("section", { class: "player", "data-testid": "live" }, h("h3", {}, "Live view (read-only)"), canvas, info);
  let trajectoryId: number | null = null;
  let scene: SceneSpec | null = null;
  let nextT = -1;
  let stopped = false;
  let handle: number | null = null;
  const draw = throttleRAF((f: ReplayFrame) => {
    if (scene !== null) drawFrame(canvas, scene, f);
  });
  const tick = async (): Promise<void> => {
    try {
      const live = await adminApi.live(participantId, trajectoryId, nextT);
      if (live.trajectory_id === null) {
        info.textContent = "No trajectory yet.";
      } else {
        if (live.scene !== null) scene = live.scene;
        trajectoryId = live.trajectory_id;
        nextT = live.next_t;
        const last = live.frames[live.frames.length - 1];
        if (last !== undefined) draw(last);
        info.textContent = `trajectory ${live.trajectory_id} (${live.kind ?? "?"}, ${live.status ?? "?"}) at t = ${nextT}`;
      }
    } catch (e) {
      info.textContent = e instanceof Error ? e.message : String(e);
    }
    if (!stopped) handle = window.setTimeout(() => void tick(), pollMs);
  };
  void tick();
  return {
    el,
    dispose: () => {
      stopped = true;
      if (handle !== null) clearTimeout(handle);
      draw.cancel();
    },
  };
}

