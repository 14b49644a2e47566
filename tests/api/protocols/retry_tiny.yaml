# tests/study/protocols/tiny.yaml with jobs tried twice and retried at once: what the
# failed-job test (tests/browser/test_failed_job_retry.py) needs to fail a job for good
# quickly.
name: retry_tiny
version: "1"
title: "Tiny test protocol"
settings:
  control_hz: 10
  horizon: 60
  allow_hc_redo: true
  max_hc_attempts: 2
  policy_preset: fast
  labelling: {min_fraction: 0.5}
  jobs: {max_attempts: 2, backoff_s: 0}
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
