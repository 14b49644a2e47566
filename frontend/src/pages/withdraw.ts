/**
 * Withdrawing at any time, from the top bar: the participant chooses whether what was
 * recorded is kept for the study or deleted, and confirms with their code (the same
 * confirmation the experimenter's deletion asks for). The server audits it either way.
 */
import { api } from "../api/client.js";
import type { AppContext } from "../context.js";
import { h } from "../dom.js";

/** The "Withdraw" button and its dialog, appended to `bar`; returns the button. */
export function withdrawControl(bar: HTMLElement, ctx: AppContext): HTMLButtonElement {
  const open = h("button", { type: "button", class: "link", id: "withdraw-open", text: "Withdraw from the study" });
  const keep = h("input", { type: "radio", name: "withdraw-data", value: "keep", id: "withdraw-keep", checked: true });
  const drop = h("input", { type: "radio", name: "withdraw-data", value: "delete", id: "withdraw-delete" });
  const code = h("input", { type: "text", id: "withdraw-code", autocomplete: "off", required: true });
  const reason = h("textarea", { id: "withdraw-reason", rows: 2, maxlength: 2000 });
  const confirm = h("button", { type: "submit", class: "primary", text: "Withdraw now", id: "withdraw-confirm" });
  const cancel = h("button", { type: "button", text: "Cancel" });
  const problem = h("p", { class: "result fail", role: "alert", id: "withdraw-problem" });
  const form = h(
    "form",
    { method: "dialog" },
    h("h2", {}, "Withdraw from the study"),
    h("p", {}, "You can stop at any time, without giving a reason."),
    h("fieldset", {}, h("legend", {}, "What you have done so far"),
      h("label", { class: "check", for: "withdraw-keep" }, keep, " Keep it for the study"),
      h("label", { class: "check", for: "withdraw-delete" }, drop, " Delete it"),
    ),
    h("label", { for: "withdraw-code" }, "Type your participant code to confirm "),
    code,
    h("label", { for: "withdraw-reason" }, "Reason (optional)"),
    reason,
    problem,
    h("div", { class: "actions" }, confirm, cancel),
  );
  const dialog = h("dialog", { id: "withdraw-dialog", "aria-labelledby": "withdraw-title" }, form);
  form.querySelector("h2")?.setAttribute("id", "withdraw-title");
  open.addEventListener("click", () => {
    code.placeholder = ctx.participant();
    dialog.showModal();
  });
  cancel.addEventListener("click", () => dialog.close());
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    confirm.disabled = true;
    api.withdraw({ delete_data: drop.checked, reason: reason.value, confirm_code: code.value.trim() }).then(
      (out) => {
        dialog.close();
        open.hidden = true;
        ctx.show(out.state);
      },
      (err: unknown) => {
        confirm.disabled = false;
        problem.textContent = err instanceof Error ? err.message : "The study server could not be reached; try again.";
      },
    );
  });
  bar.append(open, dialog);
  return open;
}
