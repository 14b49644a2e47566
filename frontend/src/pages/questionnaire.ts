import { api, type TaskOf } from "../api/client.js";
import { h, type Disposable } from "../dom.js";
import type { AppContext } from "../context.js";

/**
 * Likert items as radio groups, NASA-TLX as 0–100 sliders in steps of 5 (must be moved; an
 * unmoved one reads "not answered" to a screen reader, not its midpoint). Answers are kept
 * as a draft in this browser's local storage while the form is open, so a reload or a
 * closed tab loses nothing; the draft goes once the server has the answers.
 */
export function questionnairePage(root: HTMLElement, t: TaskOf<"questionnaire">, ctx: AppContext): Disposable {
  const draft = questionnaireDraft(ctx.participant(), t.phase_index);
  const values = draft.load();
  const submit = h("button", { type: "submit", class: "primary", text: "Submit answers" });
  const missing = h("p", { class: "muted", "aria-live": "polite" });
  const update = (): void => {
    draft.save(values);
    const left = t.items.filter((i) => i.required && !values.has(i.id)).length;
    submit.disabled = left > 0;
    missing.textContent = left > 0 ? `${left} question${left === 1 ? "" : "s"} left to answer.` : "";
  };
  const fields = t.items.map((item) => {
    const name = `q_${item.id}`;
    if (item.type === "likert") {
      const options: HTMLElement[] = [];
      for (let v = item.min; v <= item.max; v += item.step || 1) {
        const input = h("input", { type: "radio", name, value: v, id: `${name}_${v}`, checked: values.get(item.id) === v });
        input.addEventListener("change", () => {
          values.set(item.id, v);
          update();
        });
        options.push(h("label", { class: "likert-option", for: `${name}_${v}` }, input, h("span", {}, String(v))));
      }
      return h(
        "fieldset",
        { class: "question", "data-item": item.id },
        h("legend", {}, item.text),
        h(
          "div",
          { class: "likert" },
          item.anchors ? h("span", { class: "anchor" }, item.anchors[0]) : null,
          ...options,
          item.anchors ? h("span", { class: "anchor" }, item.anchors[1]) : null,
        ),
      );
    }
    if (item.type === "tlx") {
      const kept = values.get(item.id);
      const answered = typeof kept === "number";
      const out = h("output", { for: name, class: "tlx-value" }, answered ? String(kept) : "not answered");
      const input = h("input", {
        type: "range",
        id: name,
        min: item.min,
        max: item.max,
        step: item.step,
        value: answered ? kept : (item.min + item.max) / 2,
        class: answered ? undefined : "unanswered",
        "aria-valuetext": answered ? undefined : "not answered",
      });
      const set = (): void => {
        const v = Number(input.value);
        values.set(item.id, v);
        input.classList.remove("unanswered");
        input.removeAttribute("aria-valuetext");
        out.textContent = String(v);
        update();
      };
      input.addEventListener("input", set);
      input.addEventListener("change", set);
      return h(
        "div",
        { class: "question", "data-item": item.id },
        h("label", { for: name }, item.text),
        h(
          "div",
          { class: "tlx" },
          h("span", { class: "anchor" }, item.anchors?.[0] ?? "low"),
          input,
          h("span", { class: "anchor" }, item.anchors?.[1] ?? "high"),
          out,
        ),
      );
    }
    const area = h("textarea", { id: name, rows: 3, maxlength: item.max_length });
    const text = values.get(item.id);
    if (typeof text === "string") area.value = text;
    area.addEventListener("input", () => {
      if (area.value.trim()) values.set(item.id, area.value);
      else values.delete(item.id);
      update();
    });
    return h("div", { class: "question", "data-item": item.id }, h("label", { for: name }, item.text), area);
  });
  const form = h("form", { class: "card" }, h("h1", {}, t.title || "Questionnaire"), ...fields, missing, h("div", { class: "actions" }, submit));
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    submit.disabled = true;
    const answers = [...values.entries()].map(([item_id, v]) =>
      typeof v === "number" ? { item_id, value: v } : { item_id, text: v },
    );
    api.questionnaire({ phase_index: t.phase_index, answers }).then(
      (s) => {
        draft.clear();
        ctx.show(s);
      },
      (err) => {
        update();
        ctx.error(err);
      },
    );
  });
  root.append(form);
  update();
  return { dispose() {} };
}

/** A questionnaire's unsent answers in local storage, keyed by participant and phase. */
function questionnaireDraft(
  code: string,
  phase: number,
): { load(): Map<string, number | string>; save(v: Map<string, number | string>): void; clear(): void } {
  const key = `lfd.draft.questionnaire.${code}.${phase}`;
  const store = ((): Storage | null => {
    try {
      return window.localStorage;
    } catch {
      return null;
    }
  })();
  return {
    load() {
      try {
        const raw: unknown = JSON.parse(store?.getItem(key) ?? "{}");
        const out = new Map<string, number | string>();
        if (raw !== null && typeof raw === "object") {
          for (const [k, v] of Object.entries(raw)) if (typeof v === "number" || typeof v === "string") out.set(k, v);
        }
        return out;
      } catch {
        return new Map();
      }
    },
    save(v) {
      try {
        store?.setItem(key, JSON.stringify(Object.fromEntries(v)));
      } catch {
        // A full or disabled storage only loses the draft, never the form.
      }
    },
    clear() {
      store?.removeItem(key);
    },
  };
}
