import { api, type TaskOf } from "../api/client.js";
import { h, type Disposable } from "../dom.js";
import type { AppContext } from "../context.js";
import { CanvasStack, canvasSize } from "../render/canvas-stack.js";

/** The trained robot performs the task once; the participant may replay it, then continues. */
export function watchPage(root: HTMLElement, t: TaskOf<"watch_robot">, ctx: AppContext): Disposable {
  // Announced: the start and the end of the run, not every step (the step counter beside it
  // is silent).
  const status = h("p", { class: "muted", "aria-live": "polite", id: "watch-status" }, "Preparing the robot…");
  const counter = h("p", { class: "muted", id: "watch-step", "aria-hidden": "true" });
  const again = h("button", { type: "button", disabled: true, text: "Watch again" });
  const go = h("button", { type: "button", class: "primary", disabled: true, text: "Continue" });
  const panel = h(
    "aside",
    { class: "panel" },
    h("h1", {}, t.title || "Watch the robot"),
    h("p", {}, "This is what a successful singulation looks like: one object ends up at least 10 cm from all others (a green ring appears)."),
    status,
    counter,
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
        status.textContent = "The robot is working…";
        if (timer !== null) clearInterval(timer);
        timer = setInterval(() => {
          const f = w.frames[i];
          if (f === undefined) {
            if (timer !== null) clearInterval(timer);
            status.textContent = w.success ? "Done: the robot singulated an object." : "Done.";
            again.disabled = false;
            again.textContent = "Watch again";
            go.disabled = false;
            go.focus();
            return;
          }
          s.show(f);
          counter.textContent = `${(i / w.rate_hz).toFixed(1)} s of ${((w.frames.length - 1) / w.rate_hz).toFixed(1)} s`;
          i += 1;
        }, 1000 / w.rate_hz);
      };
      again.addEventListener("click", play);
      // With reduced motion asked for, nothing moves until the participant starts it.
      if (globalThis.matchMedia?.("(prefers-reduced-motion: reduce)").matches) {
        const first = w.frames[0];
        if (first !== undefined) s.show(first);
        again.textContent = "Play the robot's run";
        again.disabled = false;
        status.textContent = "Press Play to watch the robot.";
        again.focus();
      } else play();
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
