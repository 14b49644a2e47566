// The dashboard writes a participant's place in the protocol as a person reads it.
import { test } from "node:test";
import assert from "node:assert/strict";
import { phaseText } from "../src/admin/format.js";

test("a participant in a phase reads its number, id and block", () => {
  assert.equal(phaseText(2, 10, "initial_hc", null), "3/10 initial_hc");
  assert.equal(phaseText(6, 10, "hc_demos", "hc_block"), "7/10 hc_demos (hc_block)");
});

test("a completed participant reads done, never one past the last phase", () => {
  assert.equal(phaseText(10, 10, null, null), "10/10 done");
  assert.equal(phaseText(10, 10, "questionnaire", null), "10/10 done");
});
