/**
 * Bodies of the dashboard's API (`/api/admin`), mirroring `lfd_study.api.admin.schemas`.
 * Written by hand: the generated `api/schema.d.ts` belongs to the participant app.
 */
import type { SceneSpec } from "../protocol/teleop.js";

export interface SessionInfo {
  username: string;
  csrf_token: string;
  expires_at: string;
}
export interface ProtocolFile {
  name: string;
  title: string | null;
  valid: boolean;
}
export interface ProtocolProblem {
  file: string;
  field: string | null;
  problem: string;
}
export interface Study {
  id: number;
  name: string;
  protocol_name: string;
  protocol_version: string;
  protocol_sha256: string;
  created_at: string;
  participants: number;
  blocks: string[];
}
export interface Enrolment {
  participant_id: number;
  code: string;
  block_order: string[];
  link: string;
  qr_svg: string;
}
export interface CounterbalanceRow {
  participant_id: number;
  code: string;
  enrol_seq: number;
  block_order: string[];
  order_index: number | null;
  source: string;
  reason: string | null;
  assigned_at: string;
}
export interface StudyDetail {
  study: Study;
  settings: Record<string, unknown>;
  phases: Array<{ id: string; kind: string; title: string | null; n?: number }>;
  counterbalance: { blocks: string[]; rows: CounterbalanceRow[]; order_counts: Record<string, number> };
}
export interface Job {
  id: number;
  kind: string;
  status: string;
  attempts: number;
  progress: Record<string, unknown> | null;
  error: string | null;
  created_at: string;
  finished_at: string | null;
}
export interface ParticipantProgress {
  participant_id: number;
  code: string;
  status: string;
  block_order: string[];
  phase_index: number;
  phases_total: number;
  phase_id: string | null;
  phase_kind: string | null;
  block_id: string | null;
  demos: Record<string, number>;
  demos_in_phase: number;
  waiting_for_training: boolean;
  training: Job[];
  last_activity_at: string | null;
  connection: "teleop" | "session" | "offline";
  recording_trajectory_id: number | null;
}
export interface Progress {
  study_id: number;
  at: string;
  participants: ParticipantProgress[];
  jobs: Record<string, number>;
}
export interface TrajectoryRow {
  id: number;
  kind: string;
  phase_index: number;
  phase_id: string;
  conditions: string[];
  iteration: number | null;
  slot: number;
  attempt: number;
  status: string;
  success: boolean | null;
  kept: boolean;
  discard_reason: string | null;
  steps: number;
  labels: number;
  started_at: string;
  finished_at: string | null;
}
export interface Policy {
  id: number;
  condition: string;
  iteration: number;
  n_demos: number;
  preset: string;
  weights_sha256: string;
  code_version: string;
  created_at: string;
  training_metrics: Record<string, unknown>;
  evaluations: number;
  successes: number;
  success_rate: number | null;
  evaluation_jobs: Job[];
}
export interface ParticipantDetail {
  progress: ParticipantProgress;
  order_history: CounterbalanceRow[];
  trajectories: TrajectoryRow[];
  policies: Policy[];
  jobs: Job[];
}
export interface ReplayFrame {
  t: number;
  arm: [number, number, number, number];
  bodies: Array<[number, number, number]>;
  success: boolean;
  u: [number, number] | null;
  driver: string | null;
  label: [number, number] | null;
}
export interface Replay {
  trajectory_id: number;
  participant_id: number;
  kind: string;
  status: string;
  success: boolean | null;
  control_hz: number;
  scene: SceneSpec;
  frames: ReplayFrame[];
}
export interface Live {
  participant_id: number;
  trajectory_id: number | null;
  kind: string | null;
  status: string | null;
  scene: SceneSpec | null;
  frames: ReplayFrame[];
  next_t: number;
}
export interface AuditEvent {
  id: number;
  at: string;
  actor: string;
  action: string;
  study_id: number | null;
  participant_id: number | null;
  details: Record<string, unknown>;
}
export interface AuditPage {
  events: AuditEvent[];
  next_before_id: number | null;
}
export interface Summary {
  n: number;
  mean: number | null;
  sd: number | null;
  sem: number | null;
}
export interface AnalysisPayload {
  study_id: number;
  result: Record<string, unknown>;
  figures: string[];
}
