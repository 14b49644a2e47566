// The controls drawn at the gripper and the label drags share one scale and one frame.
import { test } from "node:test";
import assert from "node:assert/strict";
import { controlTip, FULL_SCALE_CM } from "../src/render/arrows.js";
import { dragToControl } from "../src/render/geometry.js";

const close = (a: readonly number[], b: readonly number[]): void => {
  assert.equal(a.length, b.length);
  a.forEach((x, i) => assert.ok(Math.abs(x - (b[i] as number)) < 1e-9, `${a} vs ${b}`));
};

test("a full extension at rotation 0 points FULL_SCALE_CM along +y from the gripper", () => {
  close(controlTip([0, 30, 60, 30], [0, 1]), [60, 30 + FULL_SCALE_CM]);
  // Positive rotation turns counter-clockwise: at rotation 0 the tip moves towards -x.
  close(controlTip([0, 30, 60, 30], [1, 0]), [60 - FULL_SCALE_CM, 30]);
});

test("dragging to where a control's arrow ends gives that control back", () => {
  const arm: [number, number, number, number] = [0.4, 35, 47, 28];
  for (const u of [
    [0.5, -0.25],
    [-1, 1],
    [0, 0],
  ] as Array<[number, number]>) {
    const tip = controlTip(arm, u);
    close(dragToControl([tip[0] - arm[2], tip[1] - arm[3]], arm[0], FULL_SCALE_CM), u);
  }
});
