/**
 * The device check before the first demo of a browser tab: press any button, move the
 * stick fully in each direction, remap axes and the dead zone if needed — or use the
 * keyboard. The choice is kept for the tab (a reload does not ask again). Before it, the
 * protocol's thresholds (window size, round trip, canvas) are checked: `environmentCheck`.
 */
import { api, type Schemas } from "../api/client.js";
import { h } from "../dom.js";
import {
  DEFAULT_GAMEPAD_MAPPING,
  GamepadSource,
  type InputSource,
  KEYBOARD_HINT,
  type KeyboardSource,
} from "../input/source.js";
import type { InputMapping } from "../protocol/teleop.js";

const PREF_KEY = "lfd.input";
const getPads = (): ArrayLike<Gamepad | null> => navigator.getGamepads();

export interface InputPref {
  device: "gamepad" | "keyboard";
  mapping: InputMapping;
}

/** What this tab chose before (read once per page, as the check and the episode see it). */
export function loadPref(): InputPref | null {
  try {
    const raw = sessionStorage.getItem(PREF_KEY);
    return raw === null ? null : (JSON.parse(raw) as InputPref);
  } catch {
    return null;
  }
}

function savePref(source: InputSource): void {
  sessionStorage.setItem(PREF_KEY, JSON.stringify({ device: source.device, mapping: source.mapping() }));
}

/** The source this tab chose before, if it is still there (null: run the check). */
export function savedSource(pref: InputPref | null, keyboard: KeyboardSource): InputSource | null {
  if (pref === null) return null;
  if (pref.device === "keyboard") return keyboard;
  const pad = GamepadSource.first(getPads);
  pad?.setMapping(pref.mapping);
  return pad;
}

export function describeMapping(m: InputMapping): string {
  const name = (a: string): string =>
    ({ axis0: "left stick ←→", axis1: "left stick ↑↓", axis2: "right stick ←→", axis3: "right stick ↑↓" })[a] ?? a;
  return `Rotation: ${name(m.rotation)}${m.invert_rotation ? " (inverted)" : ""} · Extension: ${name(m.extension)}${
    m.invert_extension ? " (inverted)" : ""
  } · dead zone ${Math.round(m.dead_zone * 100)}%`;
}

/** The remapping controls of a found gamepad (re-rendered by "Default mapping"). */
function renderMapping(box: HTMLElement, pad: GamepadSource): void {
  const m = pad.mapping();
  const n = Math.max(2, pad.axisCount());
  const select = (key: "rotation" | "extension"): HTMLSelectElement => {
    const s = h("select", { id: `map-${key}` });
    for (let i = 0; i < n; i++) {
      const o = h("option", { value: `axis${i}` }, `axis ${i}`);
      if (m[key] === `axis${i}`) o.selected = true;
      s.append(o);
    }
    s.addEventListener("change", () => pad.setMapping({ ...pad.mapping(), [key]: s.value }));
    return s;
  };
  const invert = (key: "invert_rotation" | "invert_extension"): HTMLInputElement => {
    const c = h("input", { type: "checkbox", id: `map-${key}` });
    c.checked = m[key];
    c.addEventListener("change", () => pad.setMapping({ ...pad.mapping(), [key]: c.checked }));
    return c;
  };
  const dz = h("input", { type: "range", min: 0, max: 0.5, step: 0.05, value: m.dead_zone, id: "map-deadzone" });
  dz.addEventListener("input", () => pad.setMapping({ ...pad.mapping(), dead_zone: Number(dz.value) }));
  const reset = h("button", { type: "button", class: "link", text: "Default mapping" });
  reset.addEventListener("click", () => {
    pad.setMapping(DEFAULT_GAMEPAD_MAPPING);
    renderMapping(box, pad);
  });
  box.replaceChildren(
    h("p", {}, "Default: left stick ←→ rotates the base, left stick ↑↓ extends or retracts the arm."),
    h("label", {}, "Rotation axis ", select("rotation"), " ", invert("invert_rotation"), " invert"),
    h("label", {}, "Extension axis ", select("extension"), " ", invert("invert_extension"), " invert"),
    h("label", {}, "Dead zone ", dz),
    reset,
  );
}

const DIRECTIONS = [
  ["left", "rotate left"],
  ["right", "rotate right"],
  ["up", "extend"],
  ["down", "retract"],
] as const;

/**
 * Run the check in `panel` (below `heading`); `ready` gets the chosen source, which is
 * remembered for the tab. Returns the function that stops the check's polling.
 */
export function deviceCheck(
  panel: HTMLElement,
  heading: HTMLElement,
  pref: InputPref | null,
  keyboard: KeyboardSource,
  ready: (source: InputSource) => void,
): () => void {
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

  const loop = (): void => {
    raf = requestAnimationFrame(loop);
    if (pad === null) {
      pad = GamepadSource.first(getPads);
      if (pad !== null && pref?.device === "gamepad") pad.setMapping(pref.mapping);
      if (pad !== null) renderMapping(mappingBox, pad);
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
    axes.replaceChildren(
      ...Array.from(pad.rawAxes()).map((v, i) =>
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
      ...DIRECTIONS.map(([k, label]) => h("li", { class: reached[k] ? "ok" : "" }, `${reached[k] ? "✓" : "○"} ${label}`)),
    );
    done.disabled = !(pressed && reached.left && reached.right && reached.up && reached.down);
  };
  const stop = (): void => cancelAnimationFrame(raf);
  const choose = (source: InputSource): void => {
    stop();
    savePref(source);
    ready(source);
  };
  raf = requestAnimationFrame(loop);
  done.addEventListener("click", () => {
    if (pad !== null) choose(pad);
    else stop();
  });
  useKeys.addEventListener("click", () => choose(keyboard));
  // The buttons right under the prompt and the directions still to reach, the raw axes
  // and the mapping folded away below: on an 800×600 screen the choice stays in view.
  panel.replaceChildren(
    heading,
    h("h2", {}, "Check your controller"),
    status,
    checks,
    h("div", { class: "actions" }, done, useKeys),
    h("details", { class: "mapping-details", id: "pad-details" }, h("summary", {}, "The stick's readings and which stick does what"), axes, mappingBox),
    h("p", { class: "muted" }, KEYBOARD_HINT),
  );
  useKeys.focus();
  return stop;
}

type DeviceThresholds = Schemas["DeviceCheckOut"];

async function medianRoundTripMs(n = 5): Promise<number> {
  const times: number[] = [];
  for (let i = 0; i < n; i++) {
    const start = performance.now();
    await fetch("/api/participant/ping", { cache: "no-store", credentials: "same-origin" });
    times.push(performance.now() - start);
  }
  times.sort((a, b) => a - b);
  return times[Math.floor(times.length / 2)] ?? 0;
}

function canvasWorks(): boolean {
  try {
    const c = document.createElement("canvas");
    const g = c.getContext("2d");
    if (g === null) return false;
    g.fillRect(0, 0, 1, 1);
    return g.getImageData(0, 0, 1, 1).data[3] === 255;
  } catch {
    return false;
  }
}

/**
 * Before the controller: is the window large enough, the connection fast enough and can
 * the browser draw (the protocol's thresholds; the server judges and stores each try)?
 * `passed` runs once it is; otherwise the problems are listed with "Check again".
 */
export function environmentCheck(panel: HTMLElement, heading: HTMLElement, spec: DeviceThresholds, passed: () => void): () => void {
  let stopped = false;
  const status = h("p", { "aria-live": "polite", id: "env-status" }, "Checking your browser and connection…");
  const problems = h("ul", { class: "checks", id: "env-problems" });
  const again = h("button", { type: "button", class: "primary", text: "Check again", id: "env-again", hidden: true });
  panel.replaceChildren(heading, h("h2", {}, "Check your browser"), status, problems, h("div", { class: "actions" }, again));
  const run = async (): Promise<void> => {
    again.hidden = true;
    status.textContent = "Checking your browser and connection…";
    try {
      const rtt = await medianRoundTripMs();
      const out = await api.deviceCheck({
        width: window.innerWidth,
        height: window.innerHeight,
        rtt_ms: Math.round(rtt),
        canvas_ok: !spec.require_canvas || canvasWorks(),
        input_device: "unknown",
      });
      if (stopped) return;
      if (out.passed) {
        passed();
        return;
      }
      status.textContent = "Your setup needs a change before the demonstrations:";
      problems.replaceChildren(...out.problems.map((p) => h("li", {}, p)));
    } catch {
      if (stopped) return;
      status.textContent = "The study server could not be reached. Check your connection.";
    }
    again.hidden = false;
    again.focus();
  };
  again.addEventListener("click", () => void run());
  void run();
  return () => {
    stopped = true;
  };
}
