/** How the dashboard writes times, numbers and the server's QR codes. */
import { h } from "../dom.js";
import type { ParticipantProgress } from "./api.js";

export function errorText(e: unknown): string {
  return e instanceof Error ? e.message : String(e);
}

export function connectionBadge(c: ParticipantProgress["connection"]): HTMLElement {
  const label = c === "teleop" ? "teleoperating" : c === "session" ? "connected" : "offline";
  return h("span", { class: `badge ${c}` }, label);
}

export function fmtTime(iso: string | null): string {
  if (iso === null) return "—";
  const d = new Date(iso);
  return Number.isNaN(d.getTime()) ? iso : d.toLocaleString();
}

export function ago(iso: string | null, now: number = Date.now()): string {
  if (iso === null) return "never";
  const s = Math.max(0, Math.round((now - new Date(iso).getTime()) / 1000));
  if (s < 60) return `${s}s ago`;
  if (s < 3600) return `${Math.floor(s / 60)}m ago`;
  return `${Math.floor(s / 3600)}h ago`;
}

/** A participant's place in the protocol: "3/10 initial_hc (hc_block)", or "10/10 done" once
 * completed (the server's phase index is then one past the last phase: it read "11/10"). */
export function phaseText(phaseIndex: number, total: number, phaseId: string | null, blockId: string | null): string {
  if (phaseIndex >= total || phaseId === null) return `${total}/${total} done`;
  return `${phaseIndex + 1}/${total} ${phaseId}${blockId ? ` (${blockId})` : ""}`;
}

export function fmtNum(x: unknown, digits = 3): string {
  return typeof x === "number" && Number.isFinite(x) ? x.toFixed(digits) : "—";
}

/** An SVG string from our own server (segno's QR code) placed as an image, never as markup. */
export function svgImage(svg: string, alt: string): HTMLImageElement {
  const img = h("img", { alt, class: "qr" });
  img.src = `data:image/svg+xml;charset=utf-8,${encodeURIComponent(svg)}`;
  return img;
}
