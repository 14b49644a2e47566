import { api, type TaskOf } from "../api/client.js";
import { h, type Disposable } from "../dom.js";
import type { AppContext } from "../context.js";
import { CanvasStack, canvasSize } from "../render/canvas-stack.js";

/** The trained robot performs the task once; the participant may replay it, then continues. */
export function watchPage(root: HTMLElement, t: TaskOf<"watch_robot">, ctx: AppContext): Disposable {
  const status = h("p", { class: "muted", "aria-live": "polite" }, "Preparing the robot…");
  const again = h("button", { type: "button", disabled: true, text: "Watch again" });
  const go = h("button", { type: "button", class: "primary", disabled: true, text: "Continue" });
  const panel = h(
    "aside",
    { class: "panel" },
    h("h1", {}, t.title || "Watch the robot"),
    h("p", {}, "This is what a successful singulation looks like: one object ends up at least 10 cm from all others (a green ring appears)."),
    status,
    h("div", { class: "actions" }, again, go),
  );
  const layout = h("div", { class: "layout" }, panel);
  root.append(layout);
  let timer: ReturnType<typeof setInterval> | null = null;
  let stack: CanvasStack | null = null;
  api.watch().then(
    (w) => {
      stack = new CanvasStack(w.scene, canvasSize(), "The robot's demonstration");
      layout.prepend(stack.el);
      const s = stack;
      const play = (): void => {
        let i = 0;
        again.disabled = true;
        if (timer !== null) clearInterval(timer);
        timer = setInterval(() => {
          const f = w.frames[i];
          if (f === undefined) {
            if (timer !== null) clearInterval(timer);
            status.textContent = w.success ? "Done: the robot singulated an object." : "Done.";
            again.disabled = false;
            go.disabled = false;
            go.focus();
            return;
          }
          s.show(f);
          status.textContent = `Step ${i} of ${w.frames.length - 1}`;
          i += 1;
        }, 1000 / w.rate_hz);
      };
      again.addEventListener("click", play);
      play();
    },
    (err) => ctx.error(err),
  );
  go.addEventListener("click", () => {
    go.disabled = true;
    api.advance({ phase_index: t.phase_index }).then((s) => ctx.show(s), (err) => {
      go.disabled = false;
      ctx.error(err);
    });
  });
  return {
    dispose() {
      if (timer !== null) clearInterval(timer);
      stack?.dispose();
    },
  };
}
