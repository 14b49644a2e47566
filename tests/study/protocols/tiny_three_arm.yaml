# The smallest three-arm protocol (HC, RC, HG-DAgger interventions): shared demos, three
# counterbalanced blocks, training and evaluation. Used by the intervention tests.
name: tiny_three_arm
version: "1"
title: "Tiny three-arm test protocol"
settings:
  control_hz: 10
  horizon: 20
  allow_hc_redo: false
  policy_preset: fast
  labelling: {min_fraction: 0.5}
  seed: 13
phases:
  - {kind: consent, id: consent, version: "t1", text: "Test consent."}
  - {kind: hc_demos, id: initial_hc, n: 2}
  - kind: counterbalanced
    id: main
    blocks:
      - id: hc_block
        condition: hc
        phases: [{kind: hc_demos, id: hc_demos, n: 2}]
      - id: rc_block
        condition: rc
        phases: [{kind: rc_iterations, id: rc_iterations, iterations: 1, n: 2}]
      - id: hg_block
        condition: hg
        phases: [{kind: hg_iterations, id: hg_iterations, iterations: 2, n: 1, speed: 0.5}]
  - {kind: train_evaluate, id: train_evaluate, at_demos: [4], conditions: [hc, rc, hg]}
