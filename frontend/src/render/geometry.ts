/**
 * The world's geometry on the client, identical to `sim.geometry` and `sim.render`:
 * table centimetres with y away from the robot; rotation 0 points the arm along +y and
 * positive rotation turns it counter-clockwise; pixels have y down from the far edge.
 */
import type { components } from "../api/schema.js";

export type Pt = [number, number];

export interface View {
  /** Canvas pixels per centimetre. */
  scale: number;
  /** Canvas height in pixels (the table's far edge is row 0). */
  size: number;
}

export function viewFor(sizePx: number, tableCm: number): View {
  return { scale: sizePx / tableCm, size: sizePx };
}

export function toPx(v: View, p: Pt): Pt {
  return [p[0] * v.scale, v.size - p[1] * v.scale];
}

export function toCm(v: View, px: Pt): Pt {
  return [px[0] / v.scale, (v.size - px[1]) / v.scale];
}

/** Gripper tip for joint values (sim.geometry.forward_kinematics). */
export function forwardKinematics(base: Pt, rotation: number, extension: number): Pt {
  return [base[0] - extension * Math.sin(rotation), base[1] + extension * Math.cos(rotation)];
}

export function worldVertices(local: ReadonlyArray<Pt>, pose: readonly [number, number, number]): Pt[] {
  const [x, y, a] = pose;
  const c = Math.cos(a);
  const s = Math.sin(a);
  return local.map(([vx, vy]) => [x + c * vx - s * vy, y + s * vx + c * vy]);
}

/** Unit vector along the arm (extension direction) at `rotation`. */
export function armDirection(rotation: number): Pt {
  return [-Math.sin(rotation), Math.cos(rotation)];
}

/** Unit vector of the tip's motion for positive rotation (counter-clockwise, across the arm). */
export function rotationDirection(rotation: number): Pt {
  return [-Math.cos(rotation), -Math.sin(rotation)];
}

/** The control bounds in the paper's units (the server's `ControlBoundsOut`). */
export type Bounds = components["schemas"]["ControlBoundsOut"];

export function clamp1(x: number): number {
  return Number.isFinite(x) ? Math.max(-1, Math.min(1, x)) : 0;
}

/**
 * A drag on the canvas (in centimetres on the table) as a normalised correction: its
 * component along the arm is extension, across it rotation. A drag of `fullScaleCm`
 * means a full-bound control; each component is clamped to [-1, 1], as the bounds do.
 */
export function dragToControl(dragCm: Pt, rotation: number, fullScaleCm: number): [number, number] {
  const a = armDirection(rotation);
  const n = rotationDirection(rotation);
  const along = dragCm[0] * a[0] + dragCm[1] * a[1];
  const across = dragCm[0] * n[0] + dragCm[1] * n[1];
  return [clamp1(across / fullScaleCm), clamp1(along / fullScaleCm)];
}

/** Inverse of `dragToControl` (where to draw the handle of a stored label). */
export function controlToDrag(u: readonly [number, number], rotation: number, fullScaleCm: number): Pt {
  const a = armDirection(rotation);
  const n = rotationDirection(rotation);
  return [
    (u[0] * n[0] + u[1] * a[0]) * fullScaleCm,
    (u[0] * n[1] + u[1] * a[1]) * fullScaleCm,
  ];
}

/** The joints after one control step (limits are the server's business; drawn as given). */
export function jointsAfter(
  rotation: number,
  extension: number,
  u: readonly [number, number],
  b: Bounds,
): [number, number] {
  return [rotation + clamp1(u[0]) * (b.rotation_deg * Math.PI) / 180, extension + clamp1(u[1]) * b.extension_cm];
}

/** Indices of singulated objects: centre at least `distance` from every other centre. */
export function singulated(centers: ReadonlyArray<Pt>, distance: number): number[] {
  const out: number[] = [];
  const d2 = distance * distance;
  centers.forEach((ci, i) => {
    const ok = centers.every((cj, j) => j === i || (ci[0] - cj[0]) ** 2 + (ci[1] - cj[1]) ** 2 >= d2);
    if (ok) out.push(i);
  });
  return out;
}
