/**
 * The labelling canvas: the participant drags a correction from the gripper — extension
 * along the arm, rotation across it — or, keyboard only, nudges it with the arrow keys and
 * saves it with Enter, and H holds it (the keyboard's equivalent of holding a drag while the
 * replay plays: every frame shown gets it until H is pressed again). Drawn over the rollout: the executed control (where the protocol
 * shows it), the label held or stored for the shown frame, the ghost of where that label
 * would put the gripper after one step, and the square of full-bound corrections.
 */
import type { Schemas } from "../api/http.js";
import { controlTip, drawArrow, drawControl, FULL_SCALE_CM } from "../render/arrows.js";
import type { CanvasStack } from "../render/canvas-stack.js";
import { clamp1, dragToControl, forwardKinematics, jointsAfter, toCm, toPx, type Pt, type View } from "../render/geometry.js";
import { tracePolygon } from "../render/scene.js";

type Rollout = Schemas["LabellingReplayOut"];
type Arm = [number, number, number, number];
export type Control = [number, number];

/** A keyboard nudge moves the correction by this much of the bound per key press. */
const KEY_STEP = 0.25;
const KEY_DELTAS: Record<string, Control> = {
  ArrowLeft: [KEY_STEP, 0],
  ArrowRight: [-KEY_STEP, 0],
  ArrowUp: [0, KEY_STEP],
  ArrowDown: [0, -KEY_STEP],
};
const CORNERS: Control[] = [
  [1, 1],
  [-1, 1],
  [-1, -1],
  [1, -1],
];

export interface LabelCanvasHooks {
  /** The index of the frame shown. */
  frame(): number;
  /** The label stored for frame `i`, if any. */
  stored(i: number): Control | null;
  /** A correction was given for the shown frame (a drag released, Enter pressed, H held);
   * null: the keyboard hold was released (nothing to store, only to redraw). */
  commit(u: Control | null): void;
}

export class LabelCanvas {
  /** The correction being dragged (normalised), held while frames pass during playback. */
  drag: Control | null = null;
  private keyLabel: Control | null = null;
  /** The correction held from the keyboard (H), applied to every frame shown. */
  private hold: Control | null = null;

  constructor(
    private readonly stack: CanvasStack,
    private readonly rollout: Rollout,
    private readonly hooks: LabelCanvasHooks,
  ) {
    const ov = stack.overlay;
    ov.addEventListener("pointerdown", (e) => {
      ov.setPointerCapture(e.pointerId);
      this.drag = this.fromPointer(e);
      stack.refreshOverlay();
    });
    ov.addEventListener("pointermove", (e) => {
      if (this.drag === null) return;
      this.drag = this.fromPointer(e) ?? this.drag;
      stack.refreshOverlay();
    });
    ov.addEventListener("pointerup", (e) => {
      if (this.drag === null) return;
      const u = this.fromPointer(e) ?? this.drag;
      this.drag = null;
      hooks.commit(u);
    });
    ov.addEventListener("pointercancel", () => {
      this.drag = null;
      stack.refreshOverlay();
    });
    ov.addEventListener("keydown", (e) => this.key(e));
    stack.overlayPainter = (g, view) => this.paint(g, view);
  }

  /** The correction held now (a drag or a keyboard hold): frames passed get it. */
  held(): Control | null {
    return this.drag ?? this.hold;
  }

  holding(): boolean {
    return this.hold !== null;
  }

  private arm(): Arm | null {
    return this.rollout.frames[this.hooks.frame()]?.arm ?? null;
  }

  private fromPointer(e: PointerEvent): Control | null {
    const arm = this.arm();
    const view = this.stack.view;
    if (arm === null || view === null) return null;
    const ov = this.stack.overlay;
    const rect = ov.getBoundingClientRect();
    const sx = ov.width / rect.width;
    const p = toCm(view, [(e.clientX - rect.left) * sx, (e.clientY - rect.top) * sx]);
    return dragToControl([p[0] - arm[2], p[1] - arm[3]], arm[0], FULL_SCALE_CM);
  }

  private key(e: KeyboardEvent): void {
    if (this.arm() === null) return;
    const base = this.hold ?? this.keyLabel ?? this.hooks.stored(this.hooks.frame()) ?? [0, 0];
    const delta = KEY_DELTAS[e.key];
    if (delta !== undefined) {
      const u: Control = [clamp1(base[0] + delta[0]), clamp1(base[1] + delta[1])];
      e.preventDefault();
      if (this.hold !== null) {
        this.hold = u;
        this.hooks.commit(u);
      } else {
        this.keyLabel = u;
        this.stack.refreshOverlay();
      }
    } else if (e.key === "h" || e.key === "H") {
      e.preventDefault();
      if (this.hold !== null) {
        this.hold = null;
        this.hooks.commit(null);
      } else {
        this.hold = this.keyLabel ?? this.hooks.stored(this.hooks.frame());
        this.keyLabel = null;
        // Nothing to hold yet: a nudge with the arrows starts the held label.
        this.hold ??= [0, 0];
        this.hooks.commit(this.hold);
      }
    } else if (e.key === "Enter" && this.keyLabel !== null) {
      const u = this.keyLabel;
      this.keyLabel = null;
      e.preventDefault();
      this.hooks.commit(u);
    }
  }

  private paint(g: CanvasRenderingContext2D, view: View): void {
    const arm = this.arm();
    if (arm === null) return;
    const index = this.hooks.frame();
    const shown = this.drag ?? this.hold ?? this.keyLabel ?? this.hooks.stored(index);
    if (this.rollout.show_executed) {
      const ex = this.rollout.executed[index];
      if (ex !== undefined) drawControl(g, view, arm, ex, { color: "rgba(80,80,90,0.55)", width: 2, head: true });
    }
    if (shown === null) {
      g.fillStyle = "rgba(0,0,0,0.55)";
      g.font = `${Math.round(view.size / 40)}px system-ui, sans-serif`;
      g.fillText("unlabelled", 10, view.size / 40 + 8);
      return;
    }
    this.paintGhost(g, view, arm, shown);
    const active = this.drag !== null || this.hold !== null || this.keyLabel !== null;
    drawControl(g, view, arm, shown, { color: active ? "#f57c00" : "#1565c0", width: 4, head: true });
    // The bound: a full-scale correction lies on this square (each component clamped).
    g.strokeStyle = "rgba(21,101,192,0.35)";
    g.lineWidth = 1;
    tracePolygon(g, view, CORNERS.map((c) => controlTip(arm, c)));
    g.stroke();
  }

  /** The virtual overlay: where this correction would put the gripper after one step. */
  private paintGhost(g: CanvasRenderingContext2D, view: View, arm: Arm, u: Control): void {
    const scene = this.rollout.scene;
    const [rot, ext] = jointsAfter(arm[0], arm[1], u, this.rollout.bounds);
    const ghost: Pt = forwardKinematics(scene.arm_base, rot, ext);
    // Drawn as an outline: one step moves the gripper about a centimetre, so a solid ghost
    // would hide the real arm underneath it.
    g.save();
    g.setLineDash([6, 4]);
    drawArrow(g, view, scene.arm_base, ghost, { color: "rgba(13,71,161,0.8)", width: 1.5 });
    g.setLineDash([]);
    g.strokeStyle = "rgba(13,71,161,0.8)";
    g.lineWidth = 2;
    const ghostPx = toPx(view, ghost);
    g.beginPath();
    g.arc(ghostPx[0], ghostPx[1], Math.max(scene.gripper_radius * view.scale, 3) + 2, 0, 2 * Math.PI);
    g.stroke();
    g.restore();
  }
}
