/**
 * Teleoperation: a device check before the first demo (press any button, live axes,
 * remapping, dead zone), then the episode over the WebSocket, then the outcome and, where
 * the protocol allows, a redo.
 */
import { api, type TaskOf } from "../api/client.js";
import { h, type Page } from "../dom.js";
import type { AppContext } from "../main.js";
import {

  DEFAULT_GAMEPAD_MAPPING,
  GamepadSource,
  KeyboardSource,
  type InputSample,
  type InputSource,
} from "../input/source.js";
import type { InputMapping } from "../protocol/teleop.js";
import { SUBPROTOCOL, type EpisodeMessage, type Frame } from "../protocol/teleop.js";
import { armDirection, rotationDirection, toPx, type View } from "../render/geometry.js";
import { browserSocketFactory, TeleopClient } from "../teleop/client.js";
import { CanvasStack, canvasSize } from "./player.js";

const PREF_KEY = "lfd.input";
const getPads = (): ArrayLike<Gamepad | null> => navigator.getGamepads();

interface InputPref {
  device: "gamepad" | "keyboard";
  mapping: InputMapping;
}

function loadPref(): InputPref | null {
  try {
    const raw = sessionStorage.getItem(PREF_KEY);
    return raw === null ? null : (JSON.parse(raw) as InputPref);
  } catch {
    return null;
  }
}

function describeMapping(m: InputMapping): string {
  const name = (a: string): string =>
    ({ axis0: "left stick ←→", axis1: "left stick ↑↓", axis2: "right stick ←→", axis3: "right stick ↑↓" })[a] ?? a;
  return `Rotation: ${name(m.rotation)}${m.invert_rotation ? " (inverted)" : ""} · Extension: ${name(m.extension)}${
    m.invert_extension ? " (inverted)" : ""
  } · dead zone ${Math.round(m.dead_zone * 100)}%`;
}

export function teleopPage(root: HTMLElement, t: TaskOf<"teleop"> | TaskOf<"review">, ctx: AppContext): Page {
  const disposers: Array<() => void> = [];
  const panel = h("aside", { class: "panel" });
  const layout = h("div", { class: "layout" }, panel);
  root.append(layout);
  const heading = h(
    "h1",
    {},
    `${t.title} — ${Math.min(t.done + 1, t.n)} of ${t.n}`,
  );

  const decide = (redo: boolean, trajectoryId: number, buttons: HTMLButtonElement[]): void => {
    buttons.forEach((b) => (b.disabled = true));
    api.teleopDecision({ phase_index: t.phase_index, trajectory_id: trajectoryId, redo }).then(
      (s) => ctx.show(s),
      (err) => {
        buttons.forEach((b) => (b.disabled = false));
        ctx.error(err);
      },
    );
  };

  const outcome = (success: boolean, canRedo: boolean, trajectoryId: number): void => {
    const result = h(
      "p",
      { class: success ? "result ok" : "result fail", role: "status", id: "outcome" },
      success ? "Success: an object is singulated." : "Not singulated this time.",
    );
    const buttons: HTMLButtonElement[] = [];
    if (canRedo) {
      const redo = h("button", { type: "button", class: "primary", text: "Redo this demonstration" });
      const keep = h("button", { type: "button", text: "Keep it and continue" });
      buttons.push(redo, keep);
      redo.addEventListener("click", () => decide(true, trajectoryId, buttons));
      keep.addEventListener("click", () => decide(false, trajectoryId, buttons));
    } else {
      const next = h("button", { type: "button", class: "primary", text: "Continue" });
      buttons.push(next);
      next.addEventListener("click", () => void ctx.refresh());
    }
    panel.replaceChildren(heading, result, h("div", { class: "actions" }, ...buttons));
    buttons[0]?.focus();
  };

  if (t.kind === "review") {
    outcome(t.success, t.can_redo, t.trajectory_id);
    return { dispose() {} };
  }

  // ---------------------------------------------------------------- device check
  const keyboard = new KeyboardSource(window);
  disposers.push(() => keyboard.dispose());
  const pref = loadPref();
  let source: InputSource = keyboard;

  const ready = (chosen: InputSource): void => {
    source = chosen;
    sessionStorage.setItem(PREF_KEY, JSON.stringify({ device: chosen.device, mapping: chosen.mapping() }));
    runEpisode();
  };

  const deviceCheck = (): void => {
    let raf = 0;
    const status = h("p", { class: "prompt", "aria-live": "polite", id: "pad-prompt" }, "Connect a gamepad and press any button on it.");
    const axes = h("div", { class: "axes", id: "axes" });
    const checks = h("ul", { class: "checks", id: "checks" });
    const mappingBox = h("div", { class: "mapping" });
    const done = h("button", { type: "button", class: "primary", disabled: true, text: "Use this gamepad", id: "pad-done" });
    const useKeys = h("button", { type: "button", text: "Use the keyboard instead", id: "use-keyboard" });
    const reached = { left: false, right: false, up: false, down: false };
    let pad: GamepadSource | null = null;
    let pressed = false;

    const renderMapping = (): void => {
      if (pad === null) return;
      const p = pad;
      const m = p.mapping();
      const n = Math.max(2, p.axisCount());
      const select = (key: "rotation" | "extension"): HTMLSelectElement => {
        const s = h("select", { id: `map-${key}` });
        for (let i = 0; i < n; i++) {
          const o = h("option", { value: `axis${i}` }, `axis ${i}`);
          if (m[key] === `axis${i}`) o.selected = true;
          s.append(o);
        }
        s.addEventListener("change", () => p.setMapping({ ...p.mapping(), [key]: s.value }));
        return s;
      };
      const invert = (key: "invert_rotation" | "invert_extension"): HTMLInputElement => {
        const c = h("input", { type: "checkbox", id: `map-${key}` });
        c.checked = m[key];
        c.addEventListener("change", () => p.setMapping({ ...p.mapping(), [key]: c.checked }));
        return c;
      };
      const dz = h("input", { type: "range", min: 0, max: 0.5, step: 0.05, value: m.dead_zone, id: "map-deadzone" });
      dz.addEventListener("input", () => p.setMapping({ ...p.mapping(), dead_zone: Number(dz.value) }));
      const reset = h("button", { type: "button", class: "link", text: "Default mapping" });
      reset.addEventListener("click", () => {
        p.setMapping(DEFAULT_GAMEPAD_MAPPING);
        renderMapping();
      });
      mappingBox.replaceChildren(
        h("p", {}, "Default: left stick ←→ rotates the base, left stick ↑↓ extends or retracts the arm."),
        h("label", {}, "Rotation axis ", select("rotation"), " ", invert("invert_rotation"), " invert"),
        h("label", {}, "Extension axis ", select("extension"), " ", invert("invert_extension"), " invert"),
        h("label", {}, "Dead zone ", dz),
        reset,
      );
    };

    const loop = (): void => {
      raf = requestAnimationFrame(loop);
      if (pad === null) {
        pad = GamepadSource.first(getPads);
        if (pad !== null && pref?.device === "gamepad") pad.setMapping(pref.mapping);
        if (pad !== null) renderMapping();
      }
      if (pad === null) return;
      const sample = pad.poll();
      if (sample === null) {
        pad = null;
        status.textContent = "The gamepad disconnected. Reconnect it and press any button.";
        return;
      }
      if (!pressed && sample.anyButton) pressed = true;
      status.textContent = pressed
        ? `Gamepad: ${pad.id()}. Now move the stick fully in each direction.`
        : `Gamepad found (${pad.id()}). Press any button on it.`;
      const raw = pad.rawAxes();
      axes.replaceChildren(
        ...Array.from(raw).map((v, i) =>
          h(
            "div",
            { class: "axis" },
            h("span", {}, `axis ${i}`),
            h("meter", { min: -1, max: 1, value: v, "aria-label": `axis ${i}` }),
            h("span", { class: "num" }, v.toFixed(2)),
          ),
        ),
      );
      if (pressed) {
        const [rot, ext] = sample.u;
        if (rot > 0.5) reached.left = true;
        if (rot < -0.5) reached.right = true;
        if (ext > 0.5) reached.up = true;
        if (ext < -0.5) reached.down = true;
      }
      checks.replaceChildren(
        ...(
          [
            ["left", "rotate left"],
            ["right", "rotate right"],
            ["up", "extend"],
            ["down", "retract"],
          ] as const
        ).map(([k, label]) => h("li", { class: reached[k] ? "ok" : "" }, `${reached[k] ? "✓" : "○"} ${label}`)),
      );
      done.disabled = !(pressed && reached.left && reached.right && reached.up && reached.down);
    };
    raf = requestAnimationFrame(loop);
    disposers.push(() => cancelAnimationFrame(raf));
    done.addEventListener("click", () => {
      cancelAnimationFrame(raf);
      if (pad !== null) ready(pad);
    });
    useKeys.addEventListener("click", () => {
      cancelAnimationFrame(raf);
      ready(keyboard);
    });
    panel.replaceChildren(
      heading,
      h("h2", {}, "Check your controller"),
      status,
      axes,
      checks,
      mappingBox,
      h("div", { class: "actions" }, done, useKeys),
      h("p", { class: "muted" }, "Keyboard: ← → (or A D) rotate, ↑ ↓ (or W S) extend and retract."),
    );
    useKeys.focus();
  };

  // ---------------------------------------------------------------- the episode
  let client: TeleopClient | null = null;
  let stack: CanvasStack | null = null;
  let lastSample: InputSample | null = null;
  let lastFrame: Frame | null = null;

  const runEpisode = (): void => {
    const info = h("dl", { class: "hud" });
    const conn = h("p", { class: "muted", "aria-live": "polite", id: "conn" }, "Connecting…");
    const begin = h("button", {
      type: "button",
      class: "primary",
      id: "begin",
      text: t.resume_t !== null ? `Resume at step ${t.resume_t}` : "Begin demonstration",
    });
    const deviceLine = h(
      "p",
      { class: "muted" },
      source.device === "gamepad" ? `Gamepad · ${describeMapping(source.mapping())}` : "Keyboard: ← → rotate, ↑ ↓ extend / retract",
    );
    const change = h("button", { type: "button", class: "link", text: "Change controller" });
    change.addEventListener("click", () => {
      client?.dispose();
      client = null;
      deviceCheck();
    });
    panel.replaceChildren(heading, deviceLine, change, info, conn, h("div", { class: "actions" }, begin));
    begin.focus();
    let step = t.resume_t ?? 0;
    let acked = -1;
    let rtt: number | null = null;
    const hud = (): void => {
      info.replaceChildren(
        h("dt", {}, "Step"),
        h("dd", { id: "step" }, `${step} / ${t.horizon}`),
        h("dt", {}, "Saved up to"),
        h("dd", { id: "acked" }, acked < 0 ? "—" : `step ${acked}`),
        h("dt", {}, "Latency"),
        h("dd", {}, rtt === null ? "—" : `${rtt.toFixed(0)} ms`),
      );
    };
    hud();

    client = new TeleopClient(browserSocketFactory(SUBPROTOCOL), source, {
      episode: (ep: EpisodeMessage) => {
        step = ep.t;
        if (stack === null) {
          stack = new CanvasStack(ep.scene, canvasSize(), "Teleoperation view: the arm, the gripper and the objects");
          stack.overlayPainter = paintCommand;
          layout.prepend(stack.el);
        } else stack.setScene(ep.scene);
        begin.remove();
        root.dataset["episode"] = String(ep.trajectory_id);
        root.dataset["episodeStart"] = String(ep.t);
        hud();
      },
      frame: (f, r) => {
        lastFrame = f;
        step = f.t;
        if (r !== null) rtt = r;
        stack?.show({ t: f.t, arm: f.arm, bodies: f.bodies, success: f.success });
        stack?.refreshOverlay();
        root.dataset["step"] = String(f.t);
        hud();
      },
      ack: (a) => {
        acked = a;
        root.dataset["acked"] = String(a);
        hud();
      },
      end: (e) => outcome(e.success, e.can_redo, e.trajectory_id),
      status: (s, detail) => {
        conn.textContent =
          s === "open" ? "Connected." : s === "reconnecting" ? "Connection lost — reconnecting…" : s === "closed" ? `Disconnected ${detail}` : "Connecting…";
      },
      error: (message, fatal) => {
        conn.textContent = message;
        if (fatal) ctx.error(new Error(message));
      },
      sample: (s) => {
        lastSample = s;
        stack?.refreshOverlay();
      },
    });
    client.connect();
    const c = client;
    begin.addEventListener("click", () => {
      begin.disabled = true;
      c.begin();
    });
    // Keyboard users: the overlay stays focusable, and keys drive the arm wherever focus is.
    if (t.resume_t !== null) {
      begin.disabled = true;
      c.begin();
    }
  };

  const paintCommand = (g: CanvasRenderingContext2D, view: View): void => {
    const s = lastSample;
    const f = lastFrame;
    const u: [number, number] = s ? s.u : [0, 0];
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
    if (f === null) return;
    // The commanded motion at the gripper, 8 cm for a full-scale command.
    const a = armDirection(f.arm[0]);
    const n = rotationDirection(f.arm[0]);
    const tip: [number, number] = [f.arm[2], f.arm[3]];
    const end: [number, number] = [tip[0] + 8 * (u[0] * n[0] + u[1] * a[0]), tip[1] + 8 * (u[0] * n[1] + u[1] * a[1])];
    const p0 = toPx(view, tip);
    const p1 = toPx(view, end);
    g.strokeStyle = "#1565c0";
    g.lineWidth = 3;
    g.beginPath();
    g.moveTo(p0[0], p0[1]);
    g.lineTo(p1[0], p1[1]);
    g.stroke();
  };

  // The check runs before the first demo of every browser tab (a reload keeps its choice).
  if (pref === null) deviceCheck();
  else if (pref.device === "gamepad") {
    const pad = GamepadSource.first(getPads);
    if (pad === null) deviceCheck();
    else {
      pad.setMapping(pref.mapping);
      source = pad;
      runEpisode();
    }
  } else runEpisode();

  return {
    dispose() {
      client?.dispose();
      stack?.dispose();
      disposers.forEach((d) => d());
    },
  };
}


