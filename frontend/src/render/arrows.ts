/**
 * Controls drawn at the gripper, the same way on every canvas: the teleoperation command,
 * a retroactive label and its drag, the executed control and label of a replayed step.
 * A full-scale control (|u| = 1 on an axis) is `FULL_SCALE_CM` long on the table — also the
 * drag length that makes a full-bound label.
 */
import { controlToDrag, toPx, type Pt, type View } from "./geometry.js";

export const FULL_SCALE_CM = 8;

/** Where the arrow of control `u` ends, starting at the gripper of `arm`. */
export function controlTip(arm: readonly [number, number, number, number], u: readonly [number, number]): Pt {
  const d = controlToDrag(u, arm[0], FULL_SCALE_CM);
  return [arm[2] + d[0], arm[3] + d[1]];
}

export interface ArrowStyle {
  color: string;
  width: number;
  /** A head at the far end (the label page's arrows have one). */
  head?: boolean;
}

/** A line between table points, with a head when the style asks for one. */
export function drawArrow(g: CanvasRenderingContext2D, view: View, fromCm: Pt, toCm: Pt, style: ArrowStyle): void {
  const from = toPx(view, fromCm);
  const to = toPx(view, toCm);
  g.save();
  g.strokeStyle = style.color;
  g.fillStyle = style.color;
  g.lineWidth = style.width;
  if (style.head === true) g.lineCap = "round";
  g.beginPath();
  g.moveTo(from[0], from[1]);
  g.lineTo(to[0], to[1]);
  g.stroke();
  const dx = to[0] - from[0];
  const dy = to[1] - from[1];
  const len = Math.hypot(dx, dy);
  if (style.head === true && len >= 4) {
    const ux = dx / len;
    const uy = dy / len;
    const s = 4 + style.width * 2;
    g.beginPath();
    g.moveTo(to[0], to[1]);
    g.lineTo(to[0] - ux * s - uy * s * 0.6, to[1] - uy * s + ux * s * 0.6);
    g.lineTo(to[0] - ux * s + uy * s * 0.6, to[1] - uy * s - ux * s * 0.6);
    g.closePath();
    g.fill();
  }
  g.restore();
}

/** The arrow of control `u` from the gripper of `arm`. */
export function drawControl(
  g: CanvasRenderingContext2D,
  view: View,
  arm: readonly [number, number, number, number],
  u: readonly [number, number],
  style: ArrowStyle,
): void {
  drawArrow(g, view, [arm[2], arm[3]], controlTip(arm, u), style);
}
