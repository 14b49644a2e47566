/**
 * The one HTTP client of both apps, typed by the generated OpenAPI operations
 * (`schema.d.ts`, never edited by hand): a call names its operation id, and its body and
 * answer are that operation's schemas. An error answer becomes an `ApiError` with the
 * server's error code (and, for a protocol upload, its problems).
 */
import type { components, operations } from "./schema.js";

export type Schemas = components["schemas"];
export type Operation = keyof operations;

type Json<T> = T extends { content: { "application/json": infer B } } ? B : never;
/** The JSON answer of an operation's 200 response. */
export type Ok<K extends Operation> = operations[K]["responses"] extends { 200: infer R } ? Json<R> : never;
/** The JSON request body of an operation. */
export type Body<K extends Operation> = operations[K] extends { requestBody: infer R } ? Json<R> : never;

export class ApiError extends Error {
  constructor(
    readonly status: number,
    readonly error: string,
    message: string,
    readonly problems: Schemas["ProtocolProblem"][] = [],
  ) {
    super(message);
  }
}

export async function request<K extends Operation>(
  method: string,
  path: string,
  body?: Body<K>,
  extraHeaders: Record<string, string> = {},
): Promise<Ok<K>> {
  const headers: Record<string, string> = { Accept: "application/json", ...extraHeaders };
  const init: RequestInit = { method, credentials: "same-origin", headers };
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
    throw new ApiError(
      res.status,
      typeof d.error === "string" ? d.error : "http_error",
      typeof d.detail === "string" ? d.detail : `request failed (${res.status})`,
      Array.isArray(d.problems) ? (d.problems as Schemas["ProtocolProblem"][]) : [],
    );
  }
  return data as Ok<K>;
}
