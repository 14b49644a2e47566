/** The Analysis tab: the numbers of `lfd_study.analysis.compute` and its figures. */
import { h, table, type Child } from "../dom.js";
import { adminApi, exportUrls } from "./api.js";
import { fmtNum } from "./format.js";

type Obj = Record<string, unknown>;
/** A summary in the analysis result (an untyped dict on the wire: `AnalysisOut.result`). */
interface Summary {
  n: number;
  mean: number | null;
  sd: number | null;
  sem: number | null;
}

function obj(x: unknown): Obj {
  return typeof x === "object" && x !== null && !Array.isArray(x) ? (x as Obj) : {};
}
function arr(x: unknown): unknown[] {
  return Array.isArray(x) ? x : [];
}
function summary(x: unknown): Summary {
  const o = obj(x);
  return {
    n: typeof o["n"] === "number" ? o["n"] : 0,
    mean: typeof o["mean"] === "number" ? o["mean"] : null,
    sd: typeof o["sd"] === "number" ? o["sd"] : null,
    sem: typeof o["sem"] === "number" ? o["sem"] : null,
  };
}
function pm(x: unknown, digits = 3): string {
  const s = summary(x);
  return s.mean === null ? `— (n = ${s.n})` : `${s.mean.toFixed(digits)} ± ${fmtNum(s.sem, digits)} (n = ${s.n})`;
}
function p(x: unknown, key = "p_value"): string {
  const v = obj(x)[key];
  return typeof v === "number" ? v.toPrecision(3) : String(obj(x)["note"] ?? "—");
}

/** What a figure shows, for its alt text (the file name says nothing to a screen reader). */
function figureAlt(name: string): string {
  const known: Record<string, string> = {
    fig5_success_vs_demos: "Line chart: success rate of the learned policy against the number of demonstrations, HC and RC, mean ± standard error (Fig. 5).",
    table1_surrogate_loss: "Bar chart: surrogate loss on held-out demonstrations, translation and rotation, HC and RC (Table I).",
    fig7_consistency: "Scatter plots: teleoperated against retroactive labels of the same frames, rotation and translation, with Pearson r (Fig. 7).",
    fig1_trajectory_overlay: "Gripper paths of HC and RC demonstrations (and HG rollouts) drawn over one initial pile (Fig. 1).",
    fig_three_conditions: "Line chart: success rate against the number of demonstrations for HC, RC and HG (interventions), mean ± standard error.",
    fig_latency_by_condition: "Histogram: round trip of every participant-driven step, one colour per condition, with the flag threshold.",
  };
  if (name in known) return known[name] ?? name;
  if (name.startsWith("questionnaire_")) return `Bar chart: questionnaire answers (${name.slice("questionnaire_".length).replace(/_/g, " ")}), HC and RC, per item.`;
  return `Figure: ${name.replace(/_/g, " ")}`;
}

export async function analysisPanel(studyId: number): Promise<HTMLElement> {
  const data = await adminApi.analysis(studyId);
  const r = data.result;
  const parts: Child[] = [];
  const participants = arr(r["participants"]).map(String);
  const excluded = arr(r["excluded"]).map(String);
  const why = obj(r["exclusion_reasons"]);
  const excludedText = excluded.map((c) => `${c} (${typeof why[c] === "string" ? why[c] : "withdrawn"})`).join("; ");
  parts.push(
    h(
      "p",
      { "data-testid": "analysis-participants" },
      `${participants.length} participant${participants.length === 1 ? "" : "s"} included (everyone enrolled and not excluded, with or without data yet)`,
      excluded.length ? `; ${excluded.length} excluded: ${excludedText}` : "",
      ". Each cell's n counts the participants measured in that cell, and the paired tests those measured in both conditions. Mean ± standard error over participants; HC vs RC compared within participants (paired t, Wilcoxon signed-rank; Holm across demonstration counts).",
    ),
  );
  const success = arr(r["success"]).map(obj);
  parts.push(h("h3", {}, "Success vs demonstrations (Fig. 5)"));
  parts.push(
    success.length === 0
      ? h("p", { class: "muted", "data-testid": "no-success" }, "No evaluated policies yet.")
      : table(
          ["demos", "HC success", "RC success", "paired t p", "Wilcoxon p", "Holm p (t)"],
          success.map((s) => {
            const paired = obj(s["paired"]);
            return [
              String(s["n_demos"]),
              pm(s["hc"]),
              pm(s["rc"]),
              p(paired["paired_t"]),
              p(paired["wilcoxon"]),
              fmtNum(s["holm_p_t"]),
            ];
          }),
          { "data-testid": "success-table" },
        ),
  );
  const bars = obj(r["baselines"]);
  parts.push(
    typeof bars["supervisor"] === "number"
      ? h(
          "p",
          { "data-testid": "success-baselines" },
          `On the same held-out states of ${String(bars["state_set_version"])}: scripted supervisor ${fmtNum(bars["supervisor"], 2)}, ` +
            `best constant control ${fmtNum(bars["best_constant"], 2)} (at ${String(bars["best_constant_control"])}), random ${fmtNum(bars["random"], 2)}.`,
        )
      : h("p", { class: "muted", "data-testid": "success-baselines" }, "Baselines not computed for this study's state set: run lfd-study sim --baselines."),
  );
  const loss = obj(r["surrogate_loss"]);
  parts.push(h("h3", {}, "Surrogate loss on held-out demonstrations (Table I)"));
  parts.push(
    table(
      ["", "HC", "RC", "paired t p"],
      [
        ["translation (mm)", pm(obj(loss["translation_mm"])["hc"]), pm(obj(loss["translation_mm"])["rc"]), p(obj(loss["translation_mm"])["paired_t"])],
        ["rotation (rad)", pm(obj(loss["rotation_rad"])["hc"], 4), pm(obj(loss["rotation_rad"])["rc"], 4), p(obj(loss["rotation_rad"])["paired_t"])],
      ],
      { "data-testid": "loss-table" },
    ),
  );
  const cons = obj(r["consistency"]);
  parts.push(h("h3", {}, "Consistency: teleoperation vs retroactive labels (Fig. 7)"));
  parts.push(
    table(
      ["frames", "Pearson r rotation", "Pearson r translation", "r angle"],
      [[String(cons["n_frames"] ?? 0), fmtNum(obj(cons["rotation"])["r"]), fmtNum(obj(cons["translation"])["r"]), fmtNum(obj(cons["angle"])["r"])]],
      { "data-testid": "consistency-table" },
    ),
  );
  const q = arr(r["questionnaire"]).map(obj);
  parts.push(h("h3", {}, "Questionnaires (NASA-TLX and others)"));
  const outside = Object.entries(obj(r["questionnaire_outside_blocks"])).filter(([, n]) => typeof n === "number" && n > 0);
  const outsideNote =
    outside.length === 0
      ? null
      : h(
          "p",
          { class: "muted", "data-testid": "answers-outside-blocks" },
          `${outside.map(([k, n]) => `${String(n)} ${k} answer${n === 1 ? "" : "s"}`).join(", ")} given outside the HC and RC blocks: they belong to neither condition, so they are not compared here (they are in the exports).`,
        );
  parts.push(
    q.length === 0
      ? h("p", { class: "muted", "data-testid": "no-answers" }, outside.length === 0 ? "No answers yet." : "No answers inside a condition block yet.")
      : table(
          ["instrument", "item", "HC", "RC", "paired t p"],
          q.map((item) => {
            const c = obj(item["comparison"]);
            return [String(item["instrument"]), String(item["item"]), pm(c["hc"], 1), pm(c["rc"], 1), p(c["paired_t"])];
          }),
        ),
  );
  if (outsideNote !== null) parts.push(outsideNote);
  parts.push(h("h3", {}, "Figures"));
  const figs = h("div", { class: "figures" });
  for (const name of data.figures) {
    const img = h("img", { alt: figureAlt(name), loading: "lazy", "data-figure": name });
    img.src = exportUrls.figure(studyId, name);
    figs.append(h("figure", {}, img, h("figcaption", {}, name)));
  }
  parts.push(figs);
  const el = h("section", { "data-testid": "analysis" });
  for (const part of parts) if (part instanceof Node) el.append(part);
  return el;
}
