/**
 * How the participation ended — completed, screened out by a check, or withdrawn: the
 * panel's code (large, selectable, with a copy button), the consent copy to keep, and, when
 * the protocol gives a redirect URL, a countdown to it with a link to go at once.
 */
import { CONSENT_COPY_URL, type TaskOf } from "../api/client.js";
import { h, paragraphs, type Disposable } from "../dom.js";

const HEADINGS = {
  completed: "Thank you",
  screened_out: "Thank you for your time",
  withdrawn: "You have withdrawn",
} as const;

export function completionPage(root: HTMLElement, t: TaskOf<"done"> | TaskOf<"stopped">): Disposable {
  const c = t.completion ?? null;
  const ending = c?.ending ?? (t.kind === "done" ? "completed" : "withdrawn");
  const card = h("section", { class: "card", id: "completion", "data-ending": ending }, h("h1", {}, HEADINGS[ending]), paragraphs(t.text));
  let timer = 0;
  if (c !== null && c.code !== null) {
    const code = h("output", { id: "completion-code", class: "completion-code" }, c.code);
    const copy = h("button", { type: "button", text: "Copy the code" });
    copy.addEventListener("click", () => {
      void navigator.clipboard?.writeText(c.code ?? "").then(() => (copy.textContent = "Copied"), () => {});
    });
    card.append(h("p", {}, "Your completion code: ", code, " ", copy));
  }
  if (c !== null && c.redirect_url !== null) {
    const url = c.redirect_url;
    let left = Math.ceil(c.redirect_delay_s);
    const status = h("p", { id: "redirect-status", "aria-live": "polite" });
    const tick = (): void => {
      status.textContent = `Taking you back to the study panel in ${left} s…`;
      if (left <= 0) {
        window.clearInterval(timer);
        window.location.assign(url);
      }
      left -= 1;
    };
    card.append(status, h("p", {}, h("a", { href: url, id: "redirect-now" }, "Go back to the panel now")));
    tick();
    timer = window.setInterval(tick, 1000);
  } else if (c?.redirect_problem) {
    card.append(h("p", { class: "muted" }, `Enter the code on the panel yourself: ${c.redirect_problem}.`));
  }
  card.append(
    h("p", {}, h("a", { href: CONSENT_COPY_URL, target: "_blank", rel: "noopener", id: "consent-copy" }, "Your copy of the consent form (printable)")),
  );
  root.append(card);
  return { dispose: () => window.clearInterval(timer) };
}
