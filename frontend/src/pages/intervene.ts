/**
 * Intervention rollouts (HG-DAgger): the robot drives with its current policy, streamed
 * like teleoperation; the participant holds the space bar, or a gamepad trigger or
 * shoulder button, to take control, steers with the arrow keys or the stick while holding
 * it, and releases it to hand control back. The server decides who drives each step (its
 * `driver` message): the page shows that, never its own guess. A reload or a reconnect
 * resumes the rollout held, with the robot driving: a take-over is never replayed.
 */
import type { TaskOf } from "../api/client.js";
import type { AppContext } from "../context.js";
import { h, type Disposable } from "../dom.js";
import {
  GamepadSource,
  KEYBOARD_HINT,
  KeyboardSource,
  type InputSample,
  type InputSource,
} from "../input/source.js";
import { SUBPROTOCOL, type DriverMessage, type InputMapping } from "../protocol/teleop.js";
import { browserSocketFactory, TeleopClient } from "../teleop/client.js";
import { startEpisode, TeleopCanvas } from "./teleop-episode.js";

/** Standard-mapping gamepad buttons that take over: LB, RB (shoulders), LT, RT (triggers). */
const TAKEOVER_BUTTONS = [4, 5, 6, 7];

/** Is the take-over control held: the space bar, or a shoulder / trigger button. */
class TakeoverButton {
  private space = false;
  private readonly down = (e: KeyboardEvent): void => {
    if (e.code === "Space" || e.key === " ") {
      this.space = true;
      e.preventDefault();
    }
  };
  private readonly up = (e: KeyboardEvent): void => {
    if (e.code === "Space" || e.key === " ") this.space = false;
  };
  private readonly blur = (): void => {
    this.space = false;
  };

  constructor(private readonly pads: () => (Gamepad | null)[]) {
    window.addEventListener("keydown", this.down);
    window.addEventListener("keyup", this.up);
    window.addEventListener("blur", this.blur);
  }

  held(): boolean {
    if (this.space) return true;
    for (const p of this.pads()) {
      if (p === null || !p.connected) continue;
      if (TAKEOVER_BUTTONS.some((i) => (p.buttons[i]?.pressed ?? false) || (p.buttons[i]?.value ?? 0) > 0.5)) return true;
    }
    return false;
  }

  dispose(): void {
    window.removeEventListener("keydown", this.down);
    window.removeEventListener("keyup", this.up);
    window.removeEventListener("blur", this.blur);
  }
}

/** The stick, unless arrow keys are held: a participant with a gamepad may steer with either. */
class StickOrKeys implements InputSource {
  readonly device = "gamepad" as const;
  constructor(
    private readonly pad: GamepadSource,
    private readonly keys: KeyboardSource,
  ) {}
  id(): string {
    return this.pad.id();
  }
  mapping(): InputMapping {
    return this.pad.mapping();
  }
  poll(): InputSample | null {
    const k = this.keys.poll();
    if (k.u[0] !== 0 || k.u[1] !== 0) return k;
    return this.pad.poll();
  }
}

export function intervenePage(root: HTMLElement, t: TaskOf<"intervene">, ctx: AppContext): Disposable {
  const panel = h("aside", { class: "panel" });
  const layout = h("div", { class: "layout" }, panel);
  root.append(layout);
  const data = root.dataset;
  const pads = (): (Gamepad | null)[] => Array.from(navigator.getGamepads?.() ?? []);
  const keyboard = new KeyboardSource(window);
  const gamepad = GamepadSource.first(pads);
  const source: InputSource = gamepad !== null ? new StickOrKeys(gamepad, keyboard) : keyboard;
  const button = new TakeoverButton(pads);
  const canvas = new TeleopCanvas(layout);

  const heading = h("h1", {}, `${t.title} — ${Math.min(t.done + 1, t.n)} of ${t.n}`);
  const how = h(
    "p",
    {},
    gamepad !== null
      ? "The robot drives by itself. Hold a trigger or shoulder button to take control and steer with the stick; release it to give control back."
      : `The robot drives by itself. Hold the space bar to take control and steer while you hold it; release it to give control back. ${KEYBOARD_HINT}`,
  );
  const driver = h("p", { id: "driver", class: "driver robot", role: "status", "aria-live": "polite" }, "The robot is driving");
  const conn = h("p", { class: "muted", id: "conn" }, "Connecting…");
  const begin = h("button", { type: "button", class: "primary", id: "begin", text: "Start the robot" });
  const cont = h("button", { type: "button", class: "primary", id: "continue", text: "Continue" });
  const actions = h("div", { class: "actions" }, begin);
  panel.replaceChildren(heading, how, driver, conn, actions);

  let human = false;
  let requested: boolean | null = null;
  const showDriver = (d: DriverMessage): void => {
    human = d.driver === "human";
    requested = null;
    data["driver"] = d.driver;
    driver.className = `driver ${d.driver}`;
    driver.textContent = human ? "You are driving" : "The robot is driving";
  };
  const client = new TeleopClient(browserSocketFactory(SUBPROTOCOL), source, {
    episode: (ep) => {
      canvas.startEpisode(ep.scene);
      actions.replaceChildren();
      data["episode"] = String(ep.trajectory_id);
      data["episodeStart"] = String(ep.t);
      canvas.focus();
    },
    frame: (f) => {
      canvas.showFrame(f);
      data["step"] = String(f.t);
    },
    ack: (a) => {
      data["acked"] = String(a);
    },
    end: () => {
      data["ended"] = "1";
      void ctx.refresh();
    },
    connection: (s, detail) => {
      conn.textContent = s === "open" ? "Connected." : s === "reconnecting" ? "Connection lost — reconnecting…" : s === "closed" ? `Disconnected ${detail}` : "Connecting…";
    },
    held: (on) => {
      data["held"] = on ? "1" : "0";
      if (on) {
        actions.replaceChildren(h("p", { class: "muted" }, "The robot's run is paused where you left it."), cont);
        cont.disabled = false;
        cont.focus();
      } else actions.replaceChildren();
    },
    superseded: () => {
      conn.textContent = "This study is open in another tab — continue there, or reload this page to take it back.";
    },
    status: (s) => {
      if (s.status === "paused") conn.textContent = s.message;
      else if (s.status === "active") client.begin();
      else void ctx.refresh();
    },
    error: (message, fatal) => {
      conn.textContent = message;
      if (fatal) setTimeout(() => void ctx.refresh(), 500);
    },
    sample: (s) => canvas.showSample(s),
    driver: showDriver,
  });
  // Ask to drive (or hand back) on every change of the button; the server's answer is
  // what the indicator shows. While a request is unanswered, nothing is asked twice.
  const poll = setInterval(() => {
    const want = button.held();
    if (want !== human && requested !== want && client.requestDriver(want ? "takeover" : "handback")) requested = want;
  }, 30);
  startEpisode(client, { begin, cont, actions }, t.resume_t !== null && t.resume_t > 0);
  return {
    dispose() {
      clearInterval(poll);
      client.dispose();
      button.dispose();
      keyboard.dispose();
    },
  };
}
