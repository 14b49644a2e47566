/**
 * The recruitment panel: the study's one shareable link (and its QR code), the panel's
 * URL parameters and which one identifies a person, the cap, open/closed; counts by block
 * order and status, who is live now; and the payment CSV (panel ids with completion
 * status), downloaded only by pressing its button. Also a participant's interaction log.
 */
import { adminApi } from "./api.js";
import { fmtTime, svgImage } from "./format.js";
import { ApiError } from "../api/http.js";
import { button, h, table } from "../dom.js";
import type { Schemas } from "../api/http.js";

type Recruitment = Schemas["RecruitmentOut"];

const STATUS_NAMES: Record<string, string> = {
  active: "in progress",
  paused: "paused",
  completed: "completed",
  withdrawn: "withdrawn",
  screened_out: "screened out",
};

function message(e: unknown): string {
  return e instanceof ApiError || e instanceof Error ? e.message : "request failed";
}

function render(box: HTMLElement, studyId: number, r: Recruitment): void {
  const preset = h("select", { id: "rec-preset" }, ...[...Object.keys(r.presets), "custom"].map((k) => h("option", { value: k }, k)));
  const params = h("input", { id: "rec-params", value: r.id_params.join(", "), size: 40, "aria-describedby": "rec-params-help" });
  const key = h("input", { id: "rec-key", value: r.key_param ?? "", size: 16 });
  const cap = h("input", { id: "rec-cap", type: "number", min: 1, max: 100000, value: r.cap ?? "" });
  const known = Object.entries(r.presets).find(([, names]) => names.join(",") === r.id_params.join(","));
  preset.value = r.link === null ? "prolific" : (known?.[0] ?? "custom");
  const applyPreset = (): void => {
    const names = r.presets[preset.value];
    if (names === undefined) return;
    params.value = names.join(", ");
    key.value = names[0] ?? "";
  };
  preset.addEventListener("change", applyPreset);
  if (r.link === null) applyPreset();
  const msg = h("p", { role: "status", id: "rec-msg" });
  const save = (open: boolean): void => {
    const names = params.value.split(",").map((s) => s.trim()).filter((s) => s !== "");
    adminApi
      .setRecruitment(studyId, { is_open: open, cap: cap.value === "" ? null : Number(cap.value), id_params: names, key_param: key.value.trim() || null })
      .then((next) => render(box, studyId, next), (e: unknown) => (msg.textContent = message(e)));
  };
  const state = r.link === null ? "not opened yet" : r.full ? "full (cap reached)" : r.is_open ? "open" : "closed";
  const link = r.link === null ? h("p", { class: "muted" }, "Open the link to get the study's shareable URL.") : h(
    "div",
    { class: "split" },
    h(
      "div",
      {},
      h("p", {}, "Study link: ", h("code", { id: "rec-link" }, r.link)),
      r.panel_link !== r.link ? h("p", {}, "With the panel's parameters: ", h("code", { id: "rec-panel-link" }, r.panel_link ?? "")) : null,
      h("p", { class: "muted" }, "Each visit without a known id enrols a new participant into the least-used block order; a visit with a known id resumes that participant."),
    ),
    r.qr_svg === null ? null : svgImage(r.qr_svg, "QR code of the study link"),
  );
  const payments = button("Download payment CSV (panel ids)", () => {
    adminApi.paymentsCsv(studyId).then((blob) => {
      const a = h("a", { href: URL.createObjectURL(blob), download: `study-${studyId}-payments.csv` });
      a.click();
      URL.revokeObjectURL(a.href);
      msg.textContent = "Payment CSV downloaded (recorded in the audit log).";
    }, (e: unknown) => (msg.textContent = message(e)));
  }, { id: "rec-payments" });
  box.replaceChildren(
    h("p", {}, "Link: ", h("strong", { id: "rec-state" }, state), ` · ${r.enrolled}${r.cap === null ? "" : ` of ${r.cap}`} participants counted · ${r.live} live now`),
    link,
    h(
      "div",
      { class: "actions" },
      h("label", { for: "rec-preset" }, "Panel "), preset, " ",
      h("label", { for: "rec-params" }, "Parameters "), params, " ",
      h("label", { for: "rec-key" }, "Identifies a person "), key, " ",
      h("label", { for: "rec-cap" }, "Cap "), cap,
    ),
    h("p", { class: "muted", id: "rec-params-help" }, "Parameter names as the panel appends them to the link; leave the identifying one empty for anonymous visits. Panel ids never appear in the exports."),
    h("div", { class: "actions" }, button(r.is_open ? "Save" : "Open the link", () => save(true), { class: "primary", id: "rec-open" }), " ", button("Close the link", () => save(false), { id: "rec-close", disabled: !r.is_open })),
    msg,
    h("h2", {}, "By block order"),
    table(["block order", "participants"], r.by_order.map((o) => [o.order.join(" → ") || "—", String(o.n)]), { "data-testid": "rec-orders" }),
    h("h2", {}, "By status"),
    table(["status", "participants"], Object.entries(r.by_status).map(([k, n]) => [STATUS_NAMES[k] ?? k, String(n)]), { "data-testid": "rec-status" }),
    h("h2", {}, "Payments"),
    h("p", {}, "The payment CSV lists each panel id with the participant's code and completion status."),
    payments,
  );
}

export async function recruitmentPanel(studyId: number): Promise<HTMLElement> {
  const box = h("div", { "data-testid": "recruitment" });
  render(box, studyId, await adminApi.recruitment(studyId));
  return box;
}

const EVENT_NAMES: Record<string, string> = {
  hidden: "left the tab",
  visible: "came back to the tab",
  blur: "window lost focus",
  focus: "window focused",
  fullscreen_enter: "entered fullscreen",
  fullscreen_exit: "left fullscreen",
  pagehide: "closed or left the page",
};

/** The participant's interaction log, with the trajectories recorded while hidden. */
export async function interactionSection(pid: number): Promise<HTMLElement> {
  const log = await adminApi.interactions(pid);
  const flagged = log.hidden_trajectory_ids;
  return h(
    "div",
    { "data-testid": "interactions" },
    h("h2", {}, "Interaction log"),
    flagged.length === 0
      ? h("p", { class: "muted" }, "No trajectory was recorded while the tab was hidden.")
      : h("p", { class: "warning", id: "hidden-trajectories" }, `Recorded while the tab was hidden: trajectory ${flagged.join(", ")}.`),
    log.events.length === 0
      ? h("p", { class: "muted" }, "No events yet.")
      : table(
          ["received", "event", "phase", "trajectory"],
          log.events.map((e) => [fmtTime(e.received_at), EVENT_NAMES[e.event] ?? e.event, `${e.phase_index + 1} ${e.phase_id}`, e.trajectory_id === null ? "—" : String(e.trajectory_id)]),
        ),
  );
}
