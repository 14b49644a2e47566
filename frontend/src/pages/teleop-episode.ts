/**
 * One teleoperation episode over the WebSocket: the side panel's status in the
 * participant's words (time left, whether moves are being saved, the connection), the
 * begin/resume button, and the canvas with the held command drawn over the scene, with a
 * legend for every mark. The canvas outlives an episode (changing the controller keeps it).
 */
import type { TaskOf } from "../api/client.js";
import type { AppContext } from "../context.js";
import { h } from "../dom.js";
import { KEYBOARD_HINT, type InputSample, type InputSource } from "../input/source.js";
import { SUBPROTOCOL, type EpisodeMessage, type Frame, type SceneSpec } from "../protocol/teleop.js";
import { drawControl } from "../render/arrows.js";
import { CanvasStack, canvasSize } from "../render/canvas-stack.js";
import type { View } from "../render/geometry.js";
import { browserSocketFactory, TeleopClient } from "../teleop/client.js";
import { describeMapping } from "./device-check.js";

/** What the canvas draws of a frame (a socket frame, or the HTTP preview's pose). */
type Pose = Pick<Frame, "t" | "arm" | "bodies" | "success">;

/** The scene with the command the participant holds: a joystick square and its motion. */
export class TeleopCanvas {
  private stack: CanvasStack | null = null;
  private sample: InputSample | null = null;
  private frame: Pose | null = null;
  private live = false;

  constructor(private readonly layout: HTMLElement) {}

  /** Whether an episode has drawn on the canvas (a preview must not overwrite it). */
  started(): boolean {
    return this.live;
  }

  /** The episode's scene: from now on frames come from the socket. */
  startEpisode(scene: SceneSpec): void {
    this.live = true;
    this.setScene(scene);
  }

  setScene(scene: SceneSpec): void {
    if (this.stack === null) {
      this.stack = new CanvasStack(scene, canvasSize(), "Teleoperation view: the arm, the gripper and the objects");
      this.stack.overlayPainter = (g, view) => this.paintCommand(g, view);
      this.layout.prepend(this.stack.el);
    } else this.stack.setScene(scene);
  }

  /** Move keyboard focus onto the scene (the keys drive the arm wherever focus is). */
  focus(): void {
    this.stack?.overlay.focus({ preventScroll: true });
  }

  showFrame(f: Pose): void {
    this.frame = f;
    this.stack?.show({ t: f.t, arm: f.arm, bodies: f.bodies, success: f.success });
    this.stack?.refreshOverlay();
  }

  showSample(s: InputSample): void {
    this.sample = s;
    this.stack?.refreshOverlay();
  }

  dispose(): void {
    this.stack?.dispose();
  }

  private paintCommand(g: CanvasRenderingContext2D, view: View): void {
    const u: [number, number] = this.sample ? this.sample.u : [0, 0];
    // The joystick: dot left when rotating counter-clockwise (left), up when extending.
    const r = 38 * (view.size / 600);
    const cx = view.size - r - 12;
    const cy = view.size - r - 12;
    // Each axis is bounded separately, so the command space is a square.
    g.fillStyle = "rgba(20,24,30,0.65)";
    g.fillRect(cx - r, cy - r, 2 * r, 2 * r);
    g.strokeStyle = "#fff";
    g.lineWidth = 1;
    g.beginPath();
    g.moveTo(cx - r, cy);
    g.lineTo(cx + r, cy);
    g.moveTo(cx, cy - r);
    g.lineTo(cx, cy + r);
    g.stroke();
    g.fillStyle = "#ffd54f";
    g.beginPath();
    g.arc(cx - u[0] * r, cy - u[1] * r, 6, 0, 2 * Math.PI);
    g.fill();
    // The commanded motion at the gripper.
    if (this.frame !== null) drawControl(g, view, this.frame.arm, u, { color: "#1565c0", width: 3 });
  }
}

/** An episode page's Begin and Continue buttons and the box that holds them. */
export interface EpisodeButtons {
  begin: HTMLButtonElement;
  cont: HTMLButtonElement;
  actions: HTMLElement;
}

/** Connect `client` and wire the page's buttons to it: Begin starts the episode, Continue
 * releases a held one. A resumed episode is fetched at once (its last position drawn) and
 * held for Continue; otherwise Begin takes the focus. */
export function startEpisode(client: TeleopClient, buttons: EpisodeButtons, resuming: boolean): void {
  const { begin, cont, actions } = buttons;
  client.connect();
  begin.addEventListener("click", () => {
    begin.disabled = true;
    client.begin();
  });
  cont.addEventListener("click", () => {
    cont.disabled = true;
    client.release();
  });
  if (resuming) {
    actions.replaceChildren();
    client.begin(true);
  } else begin.focus();
}

export interface EpisodeSetup {
  root: HTMLElement;
  panel: HTMLElement;
  heading: HTMLElement;
  task: TaskOf<"teleop">;
  ctx: AppContext;
  source: InputSource;
  canvas: TeleopCanvas;
  /** "Change controller": the page runs the device check again. */
  changeController: () => void;
  /** The server ended the episode. */
  ended: (success: boolean, canRedo: boolean, trajectoryId: number) => void;
}

/** Connect and run the task's episode (resuming where the server says); returns its stop. */
export function runEpisode(e: EpisodeSetup): () => void {
  const t = e.task;
  // Only a demonstration under way is held; one not begun yet waits for Begin as usual.
  const resuming = t.resume_t !== null && t.resume_t > 0;
  const info = h("dl", { class: "hud" });
  const conn = h("p", { class: "muted", "aria-live": "polite", id: "conn" }, "Connecting…");
  const begin = h("button", { type: "button", class: "primary", id: "begin", text: "Begin demonstration" });
  // A resumed demonstration waits here, its last position on screen, until the
  // participant is back at the controls (the clock does not run meanwhile).
  const cont = h("button", { type: "button", class: "primary", id: "continue", text: "Continue the demonstration" });
  const holdHint = h(
    "p",
    { class: "muted", id: "hold-hint", role: "status" },
    e.source.device === "gamepad"
      ? "The demonstration is paused where you left it. Press Continue or any button on your gamepad when you are ready."
      : "The demonstration is paused where you left it. Press Continue when you are ready.",
  );
  const holdBox = h("div", { class: "actions", id: "hold" }, cont);
  const notice = h("div", { id: "notice", role: "alert" });
  const deviceLine = h(
    "p",
    { class: "muted" },
    e.source.device === "gamepad" ? `Gamepad · ${describeMapping(e.source.mapping())}` : KEYBOARD_HINT,
  );
  const legend = h(
    "ul",
    { class: "legend", id: "teleop-legend" },
    h("li", {}, h("span", { class: "swatch square", "aria-hidden": "true" }), "dark square (bottom right): your controller; the yellow dot is where you hold it"),
    h("li", {}, h("span", { class: "swatch blue-arrow", "aria-hidden": "true" }), "blue arrow at the gripper: the move you are commanding"),
    h("li", {}, "small picture (bottom left): what the robot's camera sees"),
  );
  const change = h("button", { type: "button", class: "link", text: "Change controller" });
  change.addEventListener("click", e.changeController);
  const actions = h("div", { class: "actions" }, begin);
  e.panel.replaceChildren(e.heading, deviceLine, change, legend, info, conn, notice, actions);
  let step = t.resume_t ?? 0;
  let acked = -1;
  let rtt: number | null = null;
  const seconds = (steps: number): string => `${Math.max(0, steps / t.rate_hz).toFixed(1)} s`;
  const hud = (): void => {
    // In the participant's words: time, not steps; saved or not, not a step index; a
    // connection that is fine or slow, not milliseconds (the data attributes keep numbers).
    info.replaceChildren(
      h("dt", {}, "Time left"),
      h("dd", { id: "step" }, seconds(t.horizon - step)),
      h("dt", {}, "Your moves"),
      h("dd", { id: "acked" }, acked < 0 ? "not started" : step - acked > 3 ? "saving…" : "saved"),
      h("dt", {}, "Connection"),
      h("dd", {}, rtt === null ? "—" : rtt < 150 ? "good" : "slow (the robot may lag)"),
    );
  };
  hud();

  const data = e.root.dataset;
  let disposed = false;
  /** Show a resumable state's words and its one button (replacing Begin/Continue). */
  const showNotice = (kind: string, words: string, button: HTMLButtonElement | null): void => {
    data["notice"] = kind;
    notice.replaceChildren(h("p", { id: kind }, words), ...(button === null ? [] : [h("div", { class: "actions" }, button)]));
    actions.replaceChildren();
    button?.focus();
  };
  const clearNotice = (): void => {
    delete data["notice"];
    notice.replaceChildren();
  };
  const client = new TeleopClient(browserSocketFactory(SUBPROTOCOL), e.source, {
    episode: (ep: EpisodeMessage) => {
      step = ep.t;
      clearNotice();
      e.canvas.startEpisode(ep.scene);
      // Focus goes to the scene before the button it was on disappears (not to the body).
      if (document.activeElement === begin || document.activeElement === cont || document.activeElement === document.body) e.canvas.focus();
      actions.replaceChildren();
      data["episode"] = String(ep.trajectory_id);
      data["episodeStart"] = String(ep.t);
      hud();
    },
    frame: (f, r) => {
      step = f.t;
      if (r !== null) rtt = r;
      e.canvas.showFrame(f);
      data["step"] = String(f.t);
      hud();
    },
    ack: (a) => {
      acked = a;
      data["acked"] = String(a);
      hud();
    },
    end: (m) => e.ended(m.success, m.can_redo, m.trajectory_id),
    connection: (s, detail) => {
      conn.textContent =
        s === "open" ? "Connected." : s === "reconnecting" ? "Connection lost — reconnecting…" : s === "closed" ? `Disconnected ${detail}` : "Connecting…";
    },
    held: (on) => {
      data["held"] = on ? "1" : "0";
      if (on) {
        actions.replaceChildren(holdHint, holdBox);
        cont.disabled = false;
        cont.focus();
      } else {
        actions.replaceChildren();
        e.canvas.focus();
      }
    },
    superseded: () => {
      // Words, and a way back: this tab takes the study over again from where it stands.
      const back = h("button", { type: "button", class: "primary", id: "take-back", text: "Take it back here" });
      back.addEventListener("click", () => {
        back.disabled = true;
        void e.ctx.refresh();
      });
      showNotice("takeover", "This study is open in another tab — continue there, or take it back here.", back);
    },
    status: (s) => {
      if (s.status === "paused") showNotice("paused", s.message, null);
      else if (s.status === "active") {
        const go = h("button", { type: "button", class: "primary", id: "continue", text: "Continue the demonstration" });
        go.addEventListener("click", () => {
          go.disabled = true;
          clearNotice();
          client.begin();
        });
        showNotice("resumed", "The experimenter has resumed the study. Continue when you are ready.", go);
      } else void e.ctx.refresh();
    },
    error: (message, fatal) => {
      conn.textContent = message;
      if (!fatal) return;
      // No close code leaves the page dead: ask the server where the participant is and
      // show that page (a demonstration resumes, held, from its last stored step).
      setTimeout(() => {
        if (!disposed) void e.ctx.refresh();
      }, 500);
    },
    sample: (s) => e.canvas.showSample(s),
  });
  startEpisode(client, { begin, cont, actions }, resuming);
  return () => {
    disposed = true;
    client.dispose();
  };
}
