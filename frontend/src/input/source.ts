/**
 * Inputs behind one interface, so that the teleop page never touches `navigator` directly
 * and tests can inject a fake pad (browser test tools cannot emulate gamepads).
 */
import type { InputMapping } from "../protocol/teleop.js";

export interface InputSample {
  /** Normalised (rotation, extension) in [-1, 1]², after dead zone and inversion. */
  u: [number, number];
  /** The raw values the mapping read (axes, or key states), stored with each step. */
  raw: number[];
  /** True while any button or key is held: the "press any button" check. */
  anyButton: boolean;
}

export interface InputSource {
  readonly device: "gamepad" | "keyboard";
  id(): string;
  mapping(): InputMapping;
  /** The current sample, or null when the device is gone. */
  poll(): InputSample | null;
}

export function applyDeadZone(v: number, deadZone: number): number {
  if (!Number.isFinite(v)) return 0;
  const a = Math.abs(v);
  if (a <= deadZone) return 0;
  const scaled = (Math.min(a, 1) - deadZone) / (1 - deadZone);
  return Math.sign(v) * scaled;
}

/** Standard-mapping axes: 0 left X, 1 left Y (down = +1), 2 right X, 3 right Y. */
export const DEFAULT_GAMEPAD_MAPPING: InputMapping = {
  rotation: "axis0",
  extension: "axis1",
  invert_rotation: true,
  invert_extension: true,
  dead_zone: 0.15,
};

export function axisIndex(name: string): number | null {
  const m = /^axis(\d{1,2})$/.exec(name);
  return m === null ? null : Number(m[1]);
}

type GetGamepads = () => ArrayLike<Gamepad | null>;

export class GamepadSource implements InputSource {
  readonly device = "gamepad" as const;
  private current: InputMapping;

  constructor(
    private readonly getGamepads: GetGamepads,
    private readonly index: number,
    mapping: InputMapping = DEFAULT_GAMEPAD_MAPPING,
  ) {
    this.current = { ...mapping };
  }

  /** The first connected pad, if any. */
  static first(getGamepads: GetGamepads): GamepadSource | null {
    const pads = getGamepads();
    for (let i = 0; i < pads.length; i++) {
      const p = pads[i];
      if (p !== null && p !== undefined && p.connected) return new GamepadSource(getGamepads, p.index);
    }
    return null;
  }

  private pad(): Gamepad | null {
    const pads = this.getGamepads();
    const p = pads[this.index];
    return p !== null && p !== undefined && p.connected ? p : null;
  }

  id(): string {
    const p = this.pad();
    return p === null ? "disconnected" : `${p.id} (${p.mapping || "non-standard"})`.slice(0, 200);
  }

  axisCount(): number {
    return this.pad()?.axes.length ?? 0;
  }

  mapping(): InputMapping {
    return { ...this.current };
  }

  /** Every axis of this pad as it reads now (for the live axis check). */
  rawAxes(): number[] {
    return Array.from(this.pad()?.axes ?? []);
  }

  setMapping(m: InputMapping): void {
    this.current = { ...m };
  }

  poll(): InputSample | null {
    const p = this.pad();
    if (p === null) return null;
    const read = (name: string): number => {
      const i = axisIndex(name);
      const v = i === null ? 0 : (p.axes[i] ?? 0);
      return Number.isFinite(v) ? v : 0;
    };
    const m = this.current;
    const rRaw = read(m.rotation);
    const eRaw = read(m.extension);
    const rot = applyDeadZone(rRaw, m.dead_zone) * (m.invert_rotation ? -1 : 1);
    const ext = applyDeadZone(eRaw, m.dead_zone) * (m.invert_extension ? -1 : 1);
    let anyButton = false;
    for (const b of p.buttons) if (b.pressed) anyButton = true;
    return { u: [rot, ext], raw: [rRaw, eRaw], anyButton };
  }
}

const KEYS_ROT_POS = new Set(["ArrowLeft", "a", "A"]);
const KEYS_ROT_NEG = new Set(["ArrowRight", "d", "D"]);
const KEYS_EXT_POS = new Set(["ArrowUp", "w", "W"]);
const KEYS_EXT_NEG = new Set(["ArrowDown", "s", "S"]);

/** The one description of the keys above, shown by the controller check and the panel. */
export const KEYBOARD_HINT = "Keyboard: ← → (or A D) rotate the arm, ↑ ↓ (or W S) extend and retract it.";

export const KEYBOARD_MAPPING: InputMapping = {
  rotation: "ArrowLeft/ArrowRight,A/D",
  extension: "ArrowUp/ArrowDown,W/S",
  invert_rotation: false,
  invert_extension: false,
  dead_zone: 0,
};

/** Arrows or WASD: full-scale commands while held (left rotates counter-clockwise). */
export class KeyboardSource implements InputSource {
  readonly device = "keyboard" as const;
  private readonly held = new Set<string>();
  private readonly down = (e: KeyboardEvent): void => {
    if (this.isControlKey(e.key)) {
      this.held.add(e.key.length === 1 ? e.key.toLowerCase() : e.key);
      e.preventDefault();
    }
  };
  private readonly up = (e: KeyboardEvent): void => {
    this.held.delete(e.key.length === 1 ? e.key.toLowerCase() : e.key);
  };
  private readonly blur = (): void => this.held.clear();

  constructor(private readonly target: Pick<Window, "addEventListener" | "removeEventListener">) {
    target.addEventListener("keydown", this.down as EventListener);
    target.addEventListener("keyup", this.up as EventListener);
    target.addEventListener("blur", this.blur);
  }

  dispose(): void {
    this.target.removeEventListener("keydown", this.down as EventListener);
    this.target.removeEventListener("keyup", this.up as EventListener);
    this.target.removeEventListener("blur", this.blur);
    this.held.clear();
  }

  private isControlKey(k: string): boolean {
    return KEYS_ROT_POS.has(k) || KEYS_ROT_NEG.has(k) || KEYS_EXT_POS.has(k) || KEYS_EXT_NEG.has(k);
  }

  id(): string {
    return "keyboard";
  }

  mapping(): InputMapping {
    return { ...KEYBOARD_MAPPING };
  }

  poll(): InputSample {
    const has = (s: Set<string>): boolean => [...this.held].some((k) => s.has(k));
    const rot = (has(KEYS_ROT_POS) ? 1 : 0) - (has(KEYS_ROT_NEG) ? 1 : 0);
    const ext = (has(KEYS_EXT_POS) ? 1 : 0) - (has(KEYS_EXT_NEG) ? 1 : 0);
    return { u: [rot, ext], raw: [rot, ext], anyButton: this.held.size > 0 };
  }
}
