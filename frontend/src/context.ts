/** What every participant page may ask of the app shell (`main.ts`), and nothing more. */
import type { ParticipantState } from "./api/client.js";

export interface AppContext {
  /** Render a state the server returned (after an action). */
  show(state: ParticipantState): void;
  /** Ask the server where we are and render that. */
  refresh(): Promise<void>;
  /** Show an error without losing the page. */
  error(err: unknown): void;
  /** The participant's code (drafts kept in this browser are keyed by it). */
  participant(): string;
  /** Whether the experimenter has paused the study (pushed by the server): take no input. */
  paused(): boolean;
  /** Resolves once the study is not paused (at once when it is not). */
  whenActive(): Promise<void>;
}
