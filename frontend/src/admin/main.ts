/**
 * The experimenter dashboard: a hash-routed single page over `/api/admin`.
 *
 * Routes: `#/studies`, `#/study/<id>/<tab>`, `#/participant/<id>`, `#/audit`, `#/server`. Every view
 * returns a disposer so that polling (progress, live view) stops when the experimenter
 * navigates away. The server decides who may see what: a 401 anywhere shows the login.
 */
import "./admin.css";
import { analysisPanel } from "./analysis.js";
import { ApiError } from "../api/http.js";
import { button, h, table, type Child } from "../dom.js";
import {
  adminApi,
  exportUrls,
  setCsrf,
  type AuditEvent,
  type Enrolment,
  type ParticipantProgress,
  type Progress,
  type Study,
} from "./api.js";
import { ago, connectionBadge, errorText, fmtTime, phaseText, svgImage } from "./format.js";
import { failedJobsPanel } from "./jobs.js";
import { participantView } from "./participant.js";
import { recruitmentPanel } from "./recruitment.js";
import { serverPanel } from "./server-panel.js";

const root = document.getElementById("admin") as HTMLElement;
const userBox = document.getElementById("user") as HTMLElement;
let disposers: Array<() => void> = [];
let username: string | null = null;

const PROGRESS_POLL_MS = 1000;

function cleanup(): void {
  for (const d of disposers) d();
  disposers = [];
}

function errorBox(e: unknown): HTMLElement {
  return h("p", { class: "error", role: "alert" }, errorText(e));
}

function go(hash: string): void {
  if (location.hash === hash) void route();
  else location.hash = hash;
}

// ------------------------------------------------------------------------------ login

function showLogin(message?: string): void {
  cleanup();
  username = null;
  userBox.replaceChildren();
  const user = h("input", { id: "login-username", name: "username", autocomplete: "username", required: true });
  const pass = h("input", { id: "login-password", name: "password", type: "password", autocomplete: "current-password", required: true });
  const err = h("p", { class: "error", role: "alert", "data-testid": "login-error" }, message ?? "");
  const form = h(
    "form",
    { class: "login", "aria-label": "Log in" },
    h("h1", {}, "Experimenter login"),
    h("label", { for: "login-username" }, "Username"),
    user,
    h("label", { for: "login-password" }, "Password"),
    pass,
    h("button", { type: "submit" }, "Log in"),
    err,
  );
  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    adminApi
      .login(user.value, pass.value)
      .then((s) => {
        setCsrf(s.csrf_token);
        username = s.username;
        if (!location.hash || location.hash === "#/login") location.hash = "#/studies";
        else void route();
      })
      .catch((e: unknown) => {
        err.textContent = errorText(e);
      });
  });
  root.replaceChildren(form);
  user.focus();
}

function header(): void {
  userBox.replaceChildren(
    h("a", { href: "#/studies" }, "Studies"),
    " · ",
    h("a", { href: "#/audit" }, "Audit log"),
    " · ",
    h("a", { href: "#/server" }, "Server"),
    " · ",
    h("span", { "data-testid": "username" }, username ?? ""),
    " ",
    button("Log out", () => {
      adminApi.logout().finally(() => showLogin("Logged out."));
    }),
  );
}

// ---------------------------------------------------------------------------- studies

async function studiesView(): Promise<HTMLElement> {
  const [studies, protocols] = await Promise.all([adminApi.studies(), adminApi.protocols()]);
  const select = h("select", { id: "protocol-file", name: "protocol" });
  for (const p of protocols) {
    const opt = h("option", { value: p.name }, `${p.name}${p.title ? ` — ${p.title}` : ""}${p.valid ? "" : " (invalid)"}`);
    select.append(opt);
  }
  const file = h("input", { id: "protocol-upload", type: "file", accept: ".yaml,.yml,text/yaml" });
  const name = h("input", { id: "study-name", placeholder: "optional study name", maxlength: 200 });
  const errors = h("div", { "data-testid": "protocol-errors", "aria-live": "polite" });
  const create = async (body: { library_file?: string; upload_name?: string; upload_text?: string }): Promise<void> => {
    errors.replaceChildren();
    try {
      const study = await adminApi.createStudy({ ...body, ...(name.value ? { name: name.value } : {}) });
      go(`#/study/${study.id}/progress`);
    } catch (e) {
      if (e instanceof ApiError && e.problems.length > 0) {
        errors.append(
          h("p", { class: "error", role: "alert" }, e.message),
          table(
            ["file", "field", "problem"],
            e.problems.map((p) => [p.file, p.field ?? "—", p.problem]),
            { class: "problems" },
          ),
        );
      } else errors.append(errorBox(e));
    }
  };
  const form = h(
    "section",
    { class: "card" },
    h("h2", {}, "New study"),
    h("p", {}, h("label", { for: "protocol-file" }, "Protocol from study_protocols/ "), select, " ", button("Create from this protocol", () => void create({ library_file: select.value }), { id: "create-from-library" })),
    h("p", {}, h("label", { for: "protocol-upload" }, "…or upload a protocol file "), file, " ", button("Create from upload", () => {
      const f = file.files?.[0];
      if (f === undefined) {
        errors.replaceChildren(h("p", { class: "error" }, "Choose a YAML file first."));
        return;
      }
      void f.text().then((text) => create({ upload_name: f.name, upload_text: text }));
    }, { id: "create-from-upload" })),
    h("p", {}, h("label", { for: "study-name" }, "Name "), name),
    errors,
  );
  const list = studies.length === 0
    ? h("p", { class: "muted" }, "No studies yet.")
    : table(
        ["id", "name", "protocol", "participants", "created"],
        studies.map((s: Study) => [String(s.id), h("a", { href: `#/study/${s.id}/progress` }, s.name), `${s.protocol_name} v${s.protocol_version}`, String(s.participants), fmtTime(s.created_at)]),
        { "data-testid": "studies" },
      );
  return h("div", {}, h("h1", {}, "Studies"), list, form);
}

// ------------------------------------------------------------------------------ study

const TABS = ["progress", "enrol", "recruitment", "counterbalancing", "analysis", "exports", "audit"] as const;
type Tab = (typeof TABS)[number];

/** The participant's recent round-trip p95, flagged above the protocol's threshold. */
function latencyCell(p: ParticipantProgress): Child {
  const p95 = p.round_trip_p95_ms ?? null;
  if (p95 === null) return "—";
  const flagged = p.latency_flagged === true;
  return h(
    "span",
    { class: flagged ? "status withdrawn" : "", "data-testid": `latency-${p.code}` },
    `${Math.round(p95)} ms${flagged ? " (flagged)" : ""}`,
  );
}

function progressRow(p: ParticipantProgress): Child[] {
  const training = p.training.map((j) => {
    const pr = j.progress ?? {};
    const epoch = typeof pr["epoch"] === "number" ? ` epoch ${String(pr["epoch"])}/${String(pr["max_epochs"] ?? "?")}` : "";
    return `${j.kind} ${j.status}${epoch}`;
  });
  return [
    h("a", { href: `#/participant/${p.participant_id}` }, p.code),
    h("span", { class: `status ${p.status}` }, p.status),
    phaseText(p.phase_index, p.phases_total, p.phase_id, p.block_id),
    h(
      "span",
      { "data-testid": `demos-${p.code}` },
      `HC ${p.demos["hc"] ?? 0} · RC ${p.demos["rc"] ?? 0}${p.demos["hg"] === undefined ? "" : ` · HG ${p.demos["hg"]}`}`,
    ),
    String(p.demos_in_phase),
    p.waiting_for_training ? h("strong", {}, "waiting for training") : training.join("; ") || "—",
    h("span", { title: fmtTime(p.last_activity_at) }, ago(p.last_activity_at)),
    connectionBadge(p.connection),
    latencyCell(p),
  ];
}

function progressPanel(studyId: number, setCount: (n: number) => void): HTMLElement {
  const body = h("div", { "data-testid": "progress" }, h("p", { class: "muted" }, "Loading…"));
  const stamp = h("p", { class: "muted", "aria-live": "off" });
  let timer: number | null = null;
  let stopped = false;
  const failed = failedJobsPanel(() => undefined);
  const render = (prog: Progress): void => {
    failed.update(prog.failed_jobs);
    body.replaceChildren(
      prog.participants.length === 0
        ? h("p", { class: "muted" }, "No participants yet: enrol some.")
        : table(
            ["participant", "status", "phase", "demos kept", "in phase", "training", "last activity", "connection", "round trip p95"],
            prog.participants.map(progressRow),
            { class: "progress-table" },
          ),
      h("p", {}, `jobs: ${Object.entries(prog.jobs).map(([k, v]) => `${k} ${v}`).join(", ") || "none"}`),
    );
    stamp.textContent = `updated ${new Date(prog.at).toLocaleTimeString()}`;
    setCount(prog.participants.length);
  };
  const tick = async (): Promise<void> => {
    try {
      render(await adminApi.progress(studyId));
    } catch (e) {
      if (e instanceof ApiError && e.status === 401) return showLogin(e.message);
      body.replaceChildren(errorBox(e));
    }
    if (!stopped) timer = window.setTimeout(() => void tick(), PROGRESS_POLL_MS);
  };
  void tick();
  disposers.push(() => {
    stopped = true;
    if (timer !== null) clearTimeout(timer);
  });
  return h("div", {}, failed.el, body, stamp);
}

function enrolmentSheet(enrolled: Enrolment[]): HTMLElement {
  return h(
    "div",
    { class: "sheet", "data-testid": "enrolment" },
    h("p", { class: "warning" }, "These links are shown once (only their hashes are stored): print or copy them now."),
    button("Print", () => window.print()),
    ...enrolled.map((e) =>
      h(
        "div",
        { class: "ticket", "data-testid": "ticket" },
        svgImage(e.qr_svg, `QR code for ${e.code}`),
        h("div", {}, h("strong", {}, e.code), h("p", {}, `order: ${e.block_order.join(" → ")}`), h("p", { class: "link" }, h("code", { "data-testid": "link" }, e.link))),
      ),
    ),
  );
}

function enrolPanel(studyId: number, setCount: (n: number) => void): HTMLElement {
  const n = h("input", { id: "enrol-n", type: "number", min: 1, max: 200, value: 2 });
  const out = h("div", {});
  const go = button("Enrol", () => {
    adminApi
      .enrol(studyId, Number(n.value))
      .then((r) => {
        out.replaceChildren(enrolmentSheet(r.enrolled));
        return adminApi.study(studyId).then((s) => setCount(s.study.participants));
      })
      .catch((e: unknown) => out.replaceChildren(errorBox(e)));
  }, { id: "enrol-button" });
  return h("div", {}, h("p", {}, h("label", { for: "enrol-n" }, "Participants to enrol "), n, " ", go), out);
}

async function counterbalancePanel(studyId: number): Promise<HTMLElement> {
  const d = await adminApi.study(studyId);
  const cb = d.counterbalance;
  return h(
    "div",
    { "data-testid": "counterbalancing" },
    h("p", {}, `Blocks: ${cb.blocks.join(", ") || "none (no counterbalanced phase)"}`),
    table(["order", "participants"], Object.entries(cb.order_counts).map(([k, v]) => [k, String(v)]), { class: "counts" }),
    table(
      ["participant", "enrolment #", "block order", "order index", "source", "reason", "assigned"],
      cb.rows.map((r) => [r.code, String(r.enrol_seq + 1), r.block_order.join(" → "), r.order_index === null ? "—" : String(r.order_index), r.source, r.reason ?? "", fmtTime(r.assigned_at)]),
    ),
    h("h3", {}, "Protocol"),
    table(["phase", "kind", "n"], d.phases.map((p) => [String(p["id"]), String(p["kind"]), p["n"] === undefined ? "" : String(p["n"])])),
    h("pre", { class: "settings" }, JSON.stringify(d.settings, null, 2)),
  );
}

function exportsPanel(studyId: number): HTMLElement {
  const link = (href: string, label: string, id: string): HTMLElement =>
    h("li", {}, h("a", { href, download: "", "data-testid": id }, label));
  return h(
    "div",
    {},
    h("p", {}, "Each download is recorded in the audit log."),
    h(
      "ul",
      {},
      link(exportUrls.csv(studyId), "CSV bundle with data dictionary (zip)", "export-csv"),
      link(exportUrls.csvWithInteractions(studyId), "… with the interaction log (tab, focus, fullscreen)", "export-csv-interactions"),
      link(exportUrls.sqlite(studyId), "SQLite copy of this study", "export-sqlite"),
      link(exportUrls.sql(studyId), "SQL dump of this study", "export-sql"),
    ),
    h("p", { class: "muted" }, "A participant's policy (weights + metadata) is downloaded from their page."),
  );
}

function auditTable(events: AuditEvent[]): HTMLTableElement {
  return table(
    ["#", "when", "actor", "action", "participant", "details"],
    events.map((e) => [String(e.id), fmtTime(e.at), e.actor, e.action, e.participant_id === null ? "" : String(e.participant_id), h("code", {}, JSON.stringify(e.details))]),
    { class: "audit", "data-testid": "audit" },
  );
}

async function auditPanel(studyId: number | null): Promise<HTMLElement> {
  const el = h("div", {});
  let before: number | null = null;
  const more = button("Older entries", () => void load());
  const load = async (): Promise<void> => {
    const page = await adminApi.audit(studyId, before ?? undefined);
    el.insertBefore(auditTable(page.events), more);
    before = page.next_before_id;
    more.hidden = before === null;
  };
  el.append(more);
  await load();
  return el;
}

async function studyView(studyId: number, tab: Tab): Promise<HTMLElement> {
  const d = await adminApi.study(studyId);
  const nav = h(
    "nav",
    { class: "tabs", "aria-label": "study sections" },
    ...TABS.map((t) => h("a", { href: `#/study/${studyId}/${t}`, class: t === tab ? "active" : "", "aria-current": t === tab ? "page" : undefined, "data-tab": t }, t[0]?.toUpperCase() + t.slice(1))),
  );
  // The header's count follows enrolments and the progress poll (it was read once).
  const count = h("span", { "data-testid": "participant-count" });
  const setCount = (n: number): void => {
    count.textContent = `${n} participant${n === 1 ? "" : "s"}`;
  };
  setCount(d.study.participants);
  let panel: HTMLElement;
  if (tab === "progress") panel = progressPanel(studyId, setCount);
  else if (tab === "enrol") panel = enrolPanel(studyId, setCount);
  else if (tab === "recruitment") panel = await recruitmentPanel(studyId);
  else if (tab === "counterbalancing") panel = await counterbalancePanel(studyId);
  else if (tab === "analysis") panel = await analysisPanel(studyId);
  else if (tab === "exports") panel = exportsPanel(studyId);
  else panel = await auditPanel(studyId);
  return h(
    "div",
    {},
    h("h1", { "data-testid": "study-title" }, `${d.study.name}`),
    h("p", { class: "muted" }, `study ${d.study.id} · ${d.study.protocol_name} v${d.study.protocol_version} · sha256 ${d.study.protocol_sha256.slice(0, 12)}… · `, count),
    nav,
    h("section", { class: "panel", "data-panel": tab }, panel),
  );
}

// ------------------------------------------------------------------------ participant

// ----------------------------------------------------------------------------- router

async function route(): Promise<void> {
  cleanup();
  if (username === null) {
    try {
      const s = await adminApi.session();
      setCsrf(s.csrf_token);
      username = s.username;
    } catch {
      showLogin();
      return;
    }
  }
  header();
  const parts = location.hash.replace(/^#\/?/, "").split("/");
  const [kind, id, sub] = parts;
  root.replaceChildren(h("p", { class: "muted" }, "Loading…"));
  try {
    let view: HTMLElement;
    if (kind === "study" && id !== undefined) {
      const tab = (TABS as readonly string[]).includes(sub ?? "") ? (sub as Tab) : "progress";
      view = await studyView(Number(id), tab);
    } else if (kind === "participant" && id !== undefined) {
      view = await participantView(Number(id), { go, own: (dispose) => disposers.push(dispose) });
    }
    else if (kind === "audit") view = h("div", {}, h("h1", {}, "Audit log"), await auditPanel(null));
    else if (kind === "server") {
      const panel = serverPanel();
      disposers.push(panel.dispose);
      view = panel.el;
    }
    else view = await studiesView();
    root.replaceChildren(view);
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) return showLogin(e.message);
    root.replaceChildren(errorBox(e));
  }
}

window.addEventListener("hashchange", () => void route());
void route();
