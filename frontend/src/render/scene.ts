/**
 * Draw a scene on a canvas with the geometry and colours of the server's `render_color`:
 * table, red polygons with dark edges, green rings on singulated objects, the arm as a grey
 * link from its base disc to the gripper tip.
 */
import type { SceneSpec } from "../protocol/teleop.js";
import { singulated, toPx, viewFor, worldVertices, type Pt, type View } from "./geometry.js";

export interface Pose {
  /** rotation (rad), extension (cm), gripper x, gripper y (cm). */
  arm: readonly [number, number, number, number];
  bodies: ReadonlyArray<readonly [number, number, number]>;
}

/** Size a canvas for crisp drawing at the device pixel ratio; returns the view. */
export function fitCanvas(canvas: HTMLCanvasElement, cssSize: number, scene: SceneSpec): View {
  const dpr = globalThis.devicePixelRatio || 1;
  const px = Math.round(cssSize * dpr);
  if (canvas.width !== px || canvas.height !== px) {
    canvas.width = px;
    canvas.height = px;
    canvas.style.width = `${cssSize}px`;
    canvas.style.height = `${cssSize}px`;
  }
  return viewFor(px, scene.bounds[2] - scene.bounds[0]);
}

/** A closed path through table points (fill or stroke it after). */
export function tracePolygon(ctx: CanvasRenderingContext2D, view: View, points: ReadonlyArray<Pt>): void {
  ctx.beginPath();
  points.forEach((q, k) => {
    const [x, y] = toPx(view, q);
    if (k === 0) ctx.moveTo(x, y);
    else ctx.lineTo(x, y);
  });
  ctx.closePath();
}

export function drawScene(ctx: CanvasRenderingContext2D, view: View, scene: SceneSpec, pose: Pose): void {
  const size = view.size;
  ctx.fillStyle = scene.table_color;
  ctx.fillRect(0, 0, size, size);

  const centers: Pt[] = pose.bodies.map((b) => [b[0], b[1]]);
  ctx.lineJoin = "round";
  scene.bodies.forEach((shape, i) => {
    const p = pose.bodies[i];
    if (p === undefined) return;
    tracePolygon(ctx, view, worldVertices(shape.vertices, p));
    ctx.fillStyle = scene.object_color;
    ctx.fill();
    ctx.strokeStyle = scene.object_edge_color;
    ctx.lineWidth = Math.max(1, Math.floor(size / 256));
    ctx.stroke();
  });

  ctx.strokeStyle = scene.success_color;
  ctx.lineWidth = Math.max(2, Math.floor(size / 170));
  for (const i of singulated(centers, scene.success_distance)) {
    const c = centers[i];
    if (c === undefined) continue;
    const [x, y] = toPx(view, c);
    ctx.beginPath();
    ctx.arc(x, y, (scene.success_distance / 2) * view.scale, 0, 2 * Math.PI);
    ctx.stroke();
  }

  drawArm(ctx, view, scene, [pose.arm[2], pose.arm[3]], {
    link: scene.arm_color,
    gripper: scene.gripper_color,
  });
}

export function drawArm(
  ctx: CanvasRenderingContext2D,
  view: View,
  scene: SceneSpec,
  tip: Pt,
  colors: { link: string; gripper: string },
  alpha = 1,
): void {
  const base = toPx(view, scene.arm_base);
  const tipPx = toPx(view, tip);
  ctx.save();
  ctx.globalAlpha = alpha;
  ctx.strokeStyle = colors.link;
  ctx.lineCap = "round";
  ctx.lineWidth = Math.max(2, Math.round(scene.arm_width * view.scale));
  ctx.beginPath();
  ctx.moveTo(base[0], base[1]);
  ctx.lineTo(tipPx[0], tipPx[1]);
  ctx.stroke();
  ctx.fillStyle = colors.link;
  ctx.beginPath();
  ctx.arc(base[0], base[1], scene.base_radius * view.scale, 0, 2 * Math.PI);
  ctx.fill();
  ctx.fillStyle = colors.gripper;
  ctx.beginPath();
  ctx.arc(tipPx[0], tipPx[1], Math.max(scene.gripper_radius * view.scale, 2), 0, 2 * Math.PI);
  ctx.fill();
  ctx.restore();
}

/** The binary policy view, drawn like `render_policy_view`: white shapes on black. */
export function drawPolicyInset(ctx: CanvasRenderingContext2D, resolution: number, scene: SceneSpec, pose: Pose): void {
  const view = viewFor(resolution, scene.bounds[2] - scene.bounds[0]);
  ctx.imageSmoothingEnabled = false;
  ctx.fillStyle = "#000";
  ctx.fillRect(0, 0, resolution, resolution);
  ctx.fillStyle = "#fff";
  scene.bodies.forEach((shape, i) => {
    const p = pose.bodies[i];
    if (p === undefined) return;
    tracePolygon(ctx, view, worldVertices(shape.vertices, p));
    ctx.fill();
  });
  const [gx, gy] = toPx(view, [pose.arm[2], pose.arm[3]]);
  ctx.beginPath();
  ctx.arc(gx, gy, Math.max(scene.gripper_radius * view.scale, 1.5), 0, 2 * Math.PI);
  ctx.fill();
}
