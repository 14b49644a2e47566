/** The participant app's calls, over the shared typed client (`http.ts`). */
import { request as call, type Body, type Schemas } from "./http.js";

export { ApiError, type Schemas } from "./http.js";
export type ParticipantState = Schemas["ParticipantStateOut"];
export type Task = ParticipantState["task"];
export type TaskOf<K extends Task["kind"]> = Extract<Task, { kind: K }>;

export const api = {
  state: () => call<"getParticipantState">("GET", "/api/participant/state"),
  consent: (b: Body<"giveConsent">) => call<"giveConsent">("POST", "/api/participant/consent", b),
  advance: (b: Body<"advancePhase">) => call<"advancePhase">("POST", "/api/participant/advance", b),
  questionnaire: (b: Body<"answerQuestionnaire">) =>
    call<"answerQuestionnaire">("POST", "/api/participant/questionnaire", b),
  teleopDecision: (b: Body<"decideTeleopAttempt">) =>
    call<"decideTeleopAttempt">("POST", "/api/participant/teleop/decision", b),
  teleopPreview: () => call<"getTeleopPreview">("GET", "/api/participant/teleop/preview"),
  watch: () => call<"getWatchRollout">("GET", "/api/participant/watch"),
  rollout: () => call<"getCurrentRollout">("GET", "/api/participant/rollout"),
  putLabel: (trajectoryId: number, t: number, b: Body<"putLabel">) =>
    call<"putLabel">("PUT", `/api/participant/rollouts/${trajectoryId}/labels/${t}`, b),
  finishLabelling: (trajectoryId: number) =>
    call<"finishLabelling">("POST", `/api/participant/rollouts/${trajectoryId}/finish`),
  quiz: (b: Body<"answerQuiz">) => call<"answerQuiz">("POST", "/api/participant/quiz", b),
  deviceCheck: (b: Body<"reportDeviceCheck">) =>
    call<"reportDeviceCheck">("POST", "/api/participant/device-check", b),
  withdraw: (b: Body<"withdrawSelf">) => call<"withdrawSelf">("POST", "/api/participant/withdraw", b),
  logInteractions: (b: Body<"logInteractions">) =>
    call<"logInteractions">("POST", "/api/participant/interactions", b),
};

/** Where the consent copy (a printable page) is served. */
export const CONSENT_COPY_URL = "/api/participant/consent-copy";
/** The interaction log's text/plain twin of `logInteractions`, for `sendBeacon`. */
export const INTERACTIONS_BEACON_URL = "/api/participant/interactions/beacon";
