/**
 * A rollout on two canvases — the scene below, an overlay above — drawn at most once per
 * animation frame with the latest frame index (excalidraw's static/interactive split).
 */
import type { Schemas } from "../api/http.js";
import { h } from "../dom.js";
import type { View } from "./geometry.js";
import { throttleRAF } from "./raf.js";
import { drawPolicyInset, drawScene, fitCanvas } from "./scene.js";

type Scene = Schemas["SceneSpecOut"];

export class CanvasStack {
  readonly el: HTMLElement;
  readonly scene: HTMLCanvasElement;
  readonly overlay: HTMLCanvasElement;
  readonly inset: HTMLCanvasElement;
  view: View | null = null;
  private readonly drawScene: ReturnType<typeof throttleRAF<Schemas["PoseFrameOut"]>>;
  private readonly drawOverlay: ReturnType<typeof throttleRAF<null>>;
  overlayPainter: ((ctx: CanvasRenderingContext2D, view: View) => void) | null = null;
  private last: Schemas["PoseFrameOut"] | null = null;
  private readonly onResize = (): void => {
    this.resize(canvasSize());
    if (this.last !== null) this.drawScene(this.last);
    this.refreshOverlay();
  };

  constructor(
    private spec: Scene,
    cssSize: number,
    label: string,
  ) {
    this.scene = h("canvas", { class: "scene", "aria-hidden": "true" });
    this.overlay = h("canvas", { class: "overlay", tabindex: 0, role: "img", "aria-label": label });
    this.inset = h("canvas", { class: "inset", width: 64, height: 64, title: "What the robot's camera sees" });
    this.el = h(
      "div",
      { class: "stack" },
      this.scene,
      this.overlay,
      h("figure", { class: "inset-box" }, this.inset, h("figcaption", {}, "robot view")),
    );
    this.resize(cssSize);
    this.drawScene = throttleRAF((f) => this.paintScene(f));
    this.drawOverlay = throttleRAF(() => this.paintOverlay());
    // The canvas follows the window (a resize, a rotated tablet, a zoom).
    window.addEventListener("resize", this.onResize);
  }

  setScene(spec: Scene): void {
    this.spec = spec;
  }

  resize(cssSize: number): void {
    this.view = fitCanvas(this.scene, cssSize, this.spec);
    fitCanvas(this.overlay, cssSize, this.spec);
    this.el.style.width = `${cssSize}px`;
    this.el.style.height = `${cssSize}px`;
    // The robot-view inset keeps to a corner of the canvas at any size (a seventh of it).
    const inset = `${Math.round(Math.max(48, Math.min(96, cssSize / 7)))}px`;
    this.inset.style.width = inset;
    this.inset.style.height = inset;
  }

  show(frame: Schemas["PoseFrameOut"]): void {
    this.last = frame;
    this.drawScene(frame);
  }

  refreshOverlay(): void {
    this.drawOverlay(null);
  }

  private paintScene(f: Schemas["PoseFrameOut"]): void {
    const ctx = this.scene.getContext("2d");
    if (ctx === null || this.view === null) return;
    drawScene(ctx, this.view, this.spec, f);
    const ictx = this.inset.getContext("2d");
    if (ictx !== null) drawPolicyInset(ictx, 64, this.spec, f);
  }

  private paintOverlay(): void {
    const ctx = this.overlay.getContext("2d");
    if (ctx === null || this.view === null) return;
    ctx.clearRect(0, 0, this.overlay.width, this.overlay.height);
    this.overlayPainter?.(ctx, this.view);
  }

  dispose(): void {
    window.removeEventListener("resize", this.onResize);
    this.drawScene.cancel();
    this.drawOverlay.cancel();
  }
}

/** The side panel's width beside the canvas (style.css's `.panel`, narrower on small screens). */
export function panelWidth(): number {
  return window.innerWidth < 1100 ? 300 : 380;
}

/**
 * The canvas size that fits the window next to the side panel: 640 px on a large screen,
 * and on an 800×600 one small enough that canvas and panel sit side by side, with every
 * control in view (the top bar, the page's padding and the gap take about 110 px).
 */
export function canvasSize(): number {
  const byHeight = window.innerHeight - 110;
  if (window.innerWidth < 700) return Math.max(240, Math.min(640, window.innerWidth - 40, byHeight));
  const byWidth = window.innerWidth - panelWidth() - 64;
  return Math.max(240, Math.min(640, byHeight, byWidth));
}
