/**
 * The comprehension quiz on the instructions: one radio group per question. A wrong attempt
 * names the questions to look at again and how many tries are left; the server decides
 * (a pass moves on, the last failure ends the study with the screen-out code).
 */
import { api, type TaskOf } from "../api/client.js";
import type { AppContext } from "../context.js";
import { h, type Disposable } from "../dom.js";

export function quizPage(root: HTMLElement, t: TaskOf<"quiz">, ctx: AppContext): Disposable {
  const submit = h("button", { type: "submit", class: "primary", text: "Check my answers", id: "quiz-submit" });
  const groups = t.questions.map((q, qi) => {
    const wrong = t.wrong.includes(q.id);
    const legend = h("legend", {}, `${qi + 1}. ${q.text}`);
    const options = q.options.map((label, oi) => {
      const input = h("input", { type: "radio", name: `q-${q.id}`, value: oi, id: `q-${q.id}-${oi}`, required: true });
      return h("label", { class: "check", for: `q-${q.id}-${oi}` }, input, ` ${label}`);
    });
    const note = wrong ? h("p", { class: "result fail", id: `wrong-${q.id}` }, "This answer was not right last time.") : null;
    return h("fieldset", { class: wrong ? "question wrong" : "question" }, legend, note, ...options);
  });
  const left = t.max_attempts - t.attempt;
  const intro =
    t.attempt === 0
      ? "Before you start, answer these questions about the instructions."
      : `Some answers were not right. Read the questions again: you have ${left} ${left === 1 ? "try" : "tries"} left.`;
  const form = h(
    "form",
    { class: "card", id: "quiz" },
    h("h1", {}, t.title || "Check your understanding"),
    h("p", { role: t.attempt === 0 ? undefined : "alert", id: "quiz-intro" }, intro),
    ...groups,
    h("div", { class: "actions" }, submit),
  );
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    const answers: Record<string, number> = {};
    for (const q of t.questions) {
      const chosen = form.querySelector<HTMLInputElement>(`input[name="q-${q.id}"]:checked`);
      if (chosen === null) return;
      answers[q.id] = Number(chosen.value);
    }
    submit.disabled = true;
    api.quiz({ phase_index: t.phase_index, attempt: t.attempt, answers }).then(
      (out) => ctx.show(out.state),
      (err) => {
        submit.disabled = false;
        ctx.error(err);
      },
    );
  });
  root.append(form);
  form.querySelector<HTMLInputElement>("input")?.focus();
  return { dispose() {} };
}
