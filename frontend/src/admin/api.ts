/**
 * The dashboard's HTTP client. Every state-changing request carries the session's CSRF
 * token in `X-CSRF-Token` (the server refuses it otherwise); the token comes from the login
 * answer or `GET /api/admin/session`, never from a cookie JavaScript could read.
 */
import type {
  AnalysisPayload,
  AuditPage,
  Enrolment,
  Live,
  ParticipantDetail,
  Progress,
  ProtocolFile,
  ProtocolProblem,
  Replay,
  SessionInfo,
  Study,
  StudyDetail,
  Job,
} from "./types.js";

export class AdminApiError extends Error {
  constructor(
    readonly status: number,
    readonly error: string,
    message: string,
    readonly problems: ProtocolProblem[] = [],
  ) {
    super(message);
  }
}

let csrfToken = "";

export function setCsrf(token: string): void {
  csrfToken = token;
}

async function call<T>(method: string, path: string, body?: unknown): Promise<T> {
  const headers: Record<string, string> = { Accept: "application/json" };
  const init: RequestInit = { method, credentials: "same-origin", headers };
  if (method !== "GET") headers["X-CSRF-Token"] = csrfToken;
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const res = await fetch(path, init);
  const text = await res.text();
  let data: unknown = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = null;
  }
  if (!res.ok) {
    const d = (data ?? {}) as { detail?: unknown; error?: unknown; problems?: unknown };
    throw new AdminApiError(
      res.status,
      typeof d.error === "string" ? d.error : "http_error",
      typeof d.detail === "string" ? d.detail : `request failed (${res.status})`,
      Array.isArray(d.problems) ? (d.problems as ProtocolProblem[]) : [],
    );
  }
  return data as T;
}

const A = "/api/admin";

export const adminApi = {
  login: (username: string, password: string) =>
    call<SessionInfo>("POST", `${A}/login`, { username, password }),
  session: () => call<SessionInfo>("GET", `${A}/session`),
  logout: () => call<{ ok: boolean }>("POST", `${A}/logout`),
  protocols: () => call<ProtocolFile[]>("GET", `${A}/protocols`),
  studies: () => call<Study[]>("GET", `${A}/studies`),
  createStudy: (body: { library_file?: string; upload_name?: string; upload_text?: string; name?: string }) =>
    call<Study>("POST", `${A}/studies`, body),
  study: (id: number) => call<StudyDetail>("GET", `${A}/studies/${id}`),
  enrol: (id: number, n: number) => call<{ enrolled: Enrolment[] }>("POST", `${A}/studies/${id}/participants`, { n }),
  progress: (id: number) => call<Progress>("GET", `${A}/studies/${id}/progress`),
  audit: (id: number | null, beforeId?: number) => {
    const q = beforeId !== undefined ? `?before_id=${beforeId}` : "";
    return call<AuditPage>("GET", id === null ? `${A}/audit${q}` : `${A}/studies/${id}/audit${q}`);
  },
  participant: (id: number) => call<ParticipantDetail>("GET", `${A}/participants/${id}`),
  setStatus: (id: number, status: "active" | "paused" | "withdrawn", reason: string) =>
    call<{ ok: boolean }>("POST", `${A}/participants/${id}/status`, { status, reason }),
  deleteData: (id: number, confirmCode: string, reason: string) =>
    call<{ deleted: Record<string, number> }>("POST", `${A}/participants/${id}/delete-data`, {
      confirm_code: confirmCode,
      reason,
    }),
  overrideOrder: (id: number, blockOrder: string[], reason: string) =>
    call<{ ok: boolean }>("POST", `${A}/participants/${id}/order`, { block_order: blockOrder, reason }),
  live: (id: number, trajectoryId: number | null, afterT: number) => {
    const q = new URLSearchParams({ after_t: String(afterT) });
    if (trajectoryId !== null) q.set("trajectory_id", String(trajectoryId));
    return call<Live>("GET", `${A}/participants/${id}/live?${q.toString()}`);
  },
  replay: (trajectoryId: number) => call<Replay>("GET", `${A}/trajectories/${trajectoryId}/replay`),
  evaluate: (policyId: number) => call<{ job: Job; queued: boolean }>("POST", `${A}/policies/${policyId}/evaluate`),
  analysis: (id: number) => call<AnalysisPayload>("GET", `${A}/studies/${id}/analysis`),
};

export const exportUrls = {
  csv: (id: number) => `${A}/studies/${id}/exports/csv.zip`,
  sqlite: (id: number) => `${A}/studies/${id}/exports/sqlite`,
  sql: (id: number) => `${A}/studies/${id}/exports/dump.sql`,
  policy: (policyId: number) => `${A}/policies/${policyId}/download`,
  figure: (id: number, name: string) => `${A}/studies/${id}/analysis/figures/${encodeURIComponent(name)}.svg`,
};
