/**
 * The dashboard's calls, over the shared typed client (`../api/http.ts`). Every
 * state-changing request carries the session's CSRF token in `X-CSRF-Token` (the server
 * refuses it otherwise); the token comes from the login answer or `GET /api/admin/session`,
 * never from a cookie JavaScript could read.
 */
import { request, type Body, type Ok, type Operation, type Schemas } from "../api/http.js";

export type Study = Schemas["StudyOut"];
export type Enrolment = Schemas["EnrolmentOut"];
export type ParticipantProgress = Schemas["ParticipantProgressOut"];
export type Progress = Schemas["ProgressOut"];
export type AuditEvent = Schemas["AuditEventOut"];
export type ReplayFrame = Schemas["ReplayFrameOut"];
export type ServerMetrics = Schemas["ServerMetricsOut"];
export type FailedJob = Schemas["FailedJobOut"];

let csrfToken = "";

export function setCsrf(token: string): void {
  csrfToken = token;
}

function call<K extends Operation>(method: string, path: string, body?: Body<K>): Promise<Ok<K>> {
  return request<K>(method, path, body, method === "GET" ? {} : { "X-CSRF-Token": csrfToken });
}

const A = "/api/admin";

export const adminApi = {
  login: (username: string, password: string) => call<"adminLogin">("POST", `${A}/login`, { username, password }),
  session: () => call<"adminSession">("GET", `${A}/session`),
  logout: () => call<"adminLogout">("POST", `${A}/logout`),
  protocols: () => call<"adminListProtocols">("GET", `${A}/protocols`),
  studies: () => call<"adminListStudies">("GET", `${A}/studies`),
  createStudy: (body: Body<"adminCreateStudy">) => call<"adminCreateStudy">("POST", `${A}/studies`, body),
  study: (id: number) => call<"adminGetStudy">("GET", `${A}/studies/${id}`),
  enrol: (id: number, n: number) => call<"adminEnrol">("POST", `${A}/studies/${id}/participants`, { n }),
  progress: (id: number) => call<"adminStudyProgress">("GET", `${A}/studies/${id}/progress`),
  audit: (id: number | null, beforeId?: number) => {
    const q = beforeId !== undefined ? `?before_id=${beforeId}` : "";
    return id === null
      ? call<"adminAudit">("GET", `${A}/audit${q}`)
      : call<"adminStudyAudit">("GET", `${A}/studies/${id}/audit${q}`);
  },
  participant: (id: number) => call<"adminGetParticipant">("GET", `${A}/participants/${id}`),
  setStatus: (id: number, status: Body<"adminSetStatus">["status"], reason: string) =>
    call<"adminSetStatus">("POST", `${A}/participants/${id}/status`, { status, reason }),
  deleteData: (id: number, confirmCode: string, reason: string) =>
    call<"adminDeleteData">("POST", `${A}/participants/${id}/delete-data`, { confirm_code: confirmCode, reason }),
  overrideOrder: (id: number, blockOrder: string[], reason: string) =>
    call<"adminOverrideOrder">("POST", `${A}/participants/${id}/order`, { block_order: blockOrder, reason }),
  live: (id: number, trajectoryId: number | null, afterT: number) => {
    const q = new URLSearchParams({ after_t: String(afterT) });
    if (trajectoryId !== null) q.set("trajectory_id", String(trajectoryId));
    return call<"adminLiveView">("GET", `${A}/participants/${id}/live?${q.toString()}`);
  },
  replay: (trajectoryId: number) => call<"adminReplay">("GET", `${A}/trajectories/${trajectoryId}/replay`),
  evaluate: (policyId: number) => call<"adminEvaluatePolicy">("POST", `${A}/policies/${policyId}/evaluate`),
  retryJob: (jobId: number, reason: string) => call<"adminRetryJob">("POST", `${A}/jobs/${jobId}/retry`, { reason }),
  analysis: (id: number) => call<"adminAnalysis">("GET", `${A}/studies/${id}/analysis`),
  recruitment: (id: number) => call<"adminGetRecruitment">("GET", `${A}/studies/${id}/recruitment`),
  setRecruitment: (id: number, body: Body<"adminSetRecruitment">) =>
    call<"adminSetRecruitment">("PUT", `${A}/studies/${id}/recruitment`, body),
  interactions: (pid: number) => call<"adminGetInteractions">("GET", `${A}/participants/${pid}/interactions`),
  /** The payment CSV (panel ids): a POST with the CSRF header, answered as a file. */
  paymentsCsv: async (id: number): Promise<Blob> => {
    const res = await fetch(`${A}/studies/${id}/payments.csv`, {
      method: "POST",
      credentials: "same-origin",
      headers: { "X-CSRF-Token": csrfToken },
    });
    if (!res.ok) throw new Error(`the payment CSV was refused (${res.status})`);
    return res.blob();
  },
  server: () => call<"adminServerMetrics">("GET", `${A}/server`),
};

export const exportUrls = {
  csv: (id: number) => `${A}/studies/${id}/exports/csv.zip`,
  csvWithInteractions: (id: number) => `${A}/studies/${id}/exports/csv.zip?interaction_log=true`,
  sqlite: (id: number) => `${A}/studies/${id}/exports/sqlite`,
  sql: (id: number) => `${A}/studies/${id}/exports/dump.sql`,
  policy: (policyId: number) => `${A}/policies/${policyId}/download`,
  figure: (id: number, name: string) => `${A}/studies/${id}/analysis/figures/${encodeURIComponent(name)}.svg`,
};
