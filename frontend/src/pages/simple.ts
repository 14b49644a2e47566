import { api, type TaskOf } from "../api/client.js";
import { h, paragraphs, type Disposable } from "../dom.js";
import type { AppContext } from "../context.js";

const noop: Disposable = { dispose() {} };

export function consentPage(root: HTMLElement, t: TaskOf<"consent">, ctx: AppContext): Disposable {
  const box = h("input", { type: "checkbox", id: "agree" });
  const go = h("button", { type: "submit", class: "primary", disabled: true, text: "Continue" });
  box.addEventListener("change", () => (go.disabled = !box.checked));
  const form = h(
    "form",
    { class: "card" },
    h("h1", {}, t.title || "Consent"),
    paragraphs(t.text),
    h("p", { class: "muted" }, `Consent form version ${t.version}`),
    h("label", { class: "check", for: "agree" }, box, " I have read the above and agree to take part."),
    h("div", { class: "actions" }, go),
  );
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    go.disabled = true;
    api
      .consent({ phase_index: t.phase_index, version: t.version, agree: box.checked })
      .then((s) => ctx.show(s), (err) => {
        go.disabled = false;
        ctx.error(err);
      });
  });
  root.append(form);
  box.focus();
  return noop;
}

export function instructionsPage(root: HTMLElement, t: TaskOf<"instructions">, ctx: AppContext): Disposable {
  const go = h("button", { type: "button", class: "primary", text: "Continue" });
  go.addEventListener("click", () => {
    go.disabled = true;
    api.advance({ phase_index: t.phase_index }).then((s) => ctx.show(s), (err) => {
      go.disabled = false;
      ctx.error(err);
    });
  });
  root.append(
    h(
      "section",
      { class: "card" },
      h("h1", {}, t.title || "Instructions"),
      paragraphs(t.text),
      h(
        "ul",
        {},
        h("li", {}, "Rotate the base to swing the arm left or right; extend or retract the arm to reach."),
        h("li", {}, "Teleoperation: use a gamepad's left stick, or the arrow keys / W A S D."),
        h("li", {}, "Labelling: drag from the gripper to show what the robot should have done at that moment."),
      ),
      h("div", { class: "actions" }, go),
    ),
  );
  go.focus();
  return noop;
}

export function stoppedPage(root: HTMLElement, t: TaskOf<"stopped">, ctx: AppContext): Disposable {
  root.append(h("section", { class: "card" }, h("h1", {}, "Paused"), paragraphs(t.text)));
  const timer = setInterval(() => void ctx.refresh(), 5000);
  return { dispose: () => clearInterval(timer) };
}
