# The smallest protocol with every mechanism the store's tests need: shared demos, a
# counterbalanced HC/RC pair of blocks, training and evaluation. No watching or practice,
# so that tests spend their time on the store, not in the scripted supervisor.
name: tiny
version: "1"
title: "Tiny test protocol"
settings:
  control_hz: 10
  horizon: 60
  allow_hc_redo: true
  max_hc_attempts: 2
  policy_preset: fast
  labelling: {min_fraction: 0.5}
  jobs: {max_attempts: 3, backoff_s: 4}
  seed: 11
phases:
  - {kind: consent, id: consent, version: "t1", text: "Test consent."}
  - {kind: hc_demos, id: initial_hc, n: 2}
  - kind: counterbalanced
    id: main
    blocks:
      - id: hc_block
        condition: hc
        phases: [{kind: hc_demos, id: hc_demos, n: 1}]
      - id: rc_block
        condition: rc
        phases: [{kind: rc_iterations, id: rc_iterations, iterations: 1, n: 1}]
  - {kind: train_evaluate, id: train_evaluate, at_demos: [2, 3]}
