/** A small typed client over the generated OpenAPI types (`schema.d.ts`, never edited by hand). */
import type { components, operations } from "./schema.js";

export type Schemas = components["schemas"];
export type ParticipantState = Schemas["ParticipantStateOut"];
export type Task = ParticipantState["task"];
export type TaskOf<K extends Task["kind"]> = Extract<Task, { kind: K }>;

type Json<T> = T extends { content: { "application/json": infer B } } ? B : never;
type Ok<K extends keyof operations> = operations[K]["responses"] extends { 200: infer R } ? Json<R> : never;
type Body<K extends keyof operations> = operations[K] extends { requestBody: infer R } ? Json<R> : never;

export class ApiError extends Error {
  constructor(
    readonly status: number,
    readonly error: string,
    message: string,
  ) {
    super(message);
  }
}

async function call<K extends keyof operations>(method: string, path: string, body?: Body<K>): Promise<Ok<K>> {
  const init: RequestInit = { method, credentials: "same-origin", headers: { Accept: "application/json" } };
  if (body !== undefined) {
    init.body = JSON.stringify(body);
    init.headers = { ...init.headers, "Content-Type": "application/json" };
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
    const d = (data ?? {}) as { detail?: unknown; error?: unknown };
    throw new ApiError(
      res.status,
      typeof d.error === "string" ? d.error : "http_error",
      typeof d.detail === "string" ? d.detail : `request failed (${res.status})`,
    );
  }
  return data as Ok<K>;
}

export const api = {
  state: () => call<"getParticipantState">("GET", "/api/participant/state"),
  consent: (b: Body<"giveConsent">) => call<"giveConsent">("POST", "/api/participant/consent", b),
  advance: (b: Body<"advancePhase">) => call<"advancePhase">("POST", "/api/participant/advance", b),
  questionnaire: (b: Body<"answerQuestionnaire">) =>
    call<"answerQuestionnaire">("POST", "/api/participant/questionnaire", b),
  teleopDecision: (b: Body<"decideTeleopAttempt">) =>
    call<"decideTeleopAttempt">("POST", "/api/participant/teleop/decision", b),
  watch: () => call<"getWatchRollout">("GET", "/api/participant/watch"),
  rollout: () => call<"getCurrentRollout">("GET", "/api/participant/rollout"),
  putLabel: (trajectoryId: number, t: number, b: Body<"putLabel">) =>
    call<"putLabel">("PUT", `/api/participant/rollouts/${trajectoryId}/labels/${t}`, b),
  finishLabelling: (trajectoryId: number) =>
    call<"finishLabelling">("POST", `/api/participant/rollouts/${trajectoryId}/finish`),
};

export type Api = typeof api;
