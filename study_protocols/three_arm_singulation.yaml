# Three ways of collecting supervision, within subjects on one policy pipeline:
# HC (teleoperation), RC (retroactive labels of the robot's rollouts, DAgger, the paper's
# two) and HG (human-gated interventions, HG-DAgger: Kelly et al., ICRA 2019 — the robot
# drives with its current policy, the participant holds a button or the space bar to take
# over where it goes wrong and releases it to hand back; only the frames they drove are
# labels). Every condition starts from the same 20 teleoperated demonstrations and reaches
# 60: HC with 40 more demonstrations, RC and HG with K = 2 iterations of 20 rollouts.
# Blocks follow a balanced Latin square (study/counterbalance.py): the 6 orders of three
# conditions, participant k (0-based enrolment number) in order k mod 6, so 6, 12, ...
# participants balance every position and carry-over; 10 use orders 1-4 twice, 5-6 once.
# Not from the paper: the HG block, the NASA-TLX after each block and the final questions.
# Synthetic participants (`lfd-study simulate`) take over when the scripted supervisor's
# control differs from the robot's by more than --takeover-threshold (normalised units),
# after --reaction-steps, and hand back after --recover-steps steps of agreement.
name: three_arm_singulation
version: "1"
title: "Teaching a robot to singulate: HC vs RC vs interventions"
description: >
  HC, RC and HG (human-gated interventions) sampling compared within subjects in a
  counterbalanced order, each evaluated at 20, 40 and 60 demonstrations.
settings:
  control_hz: 10
  horizon: 100
  control_bounds: {rotation_deg: 1.5, extension_cm: 1.0}
  playback_speed: 0.5
  allow_hc_redo: false
  max_hc_attempts: 1
  policy_preset: fast
  evaluation_set: held_out_30
  labelling: {min_fraction: 1.0}
  seed: 2019
  latency_p95_flag_ms: 250
phases:
  - kind: consent
    id: consent
    version: "2019-01"
    text: |
      You are invited to take part in a study on how people teach robots. You will control
      a simulated robot arm with a gamepad or keyboard, label videos of the robot, and step
      in while the robot acts. The session takes about two and a half hours. We record your
      controls, labels and the timing of your browser under a pseudonymous code; we do not
      record your name, e-mail or IP address. You may stop at any time.
  - kind: instructions
    id: instructions
    text: |
      The robot must singulate: push one object at least 10 cm away from all the others.
      It can rotate its base (±1.5° per step) and extend its arm (±1 cm per step).
      You will teach it in three ways: by driving it yourself, by labelling videos of its
      attempts, and by watching it act and taking over when it goes wrong.
  - kind: watch_robot
    id: watch_robot
    n: 1
  - kind: practice_rc
    id: practice_rc
    n: 3
  - kind: practice_hc
    id: practice_hc
    n: 3
  - kind: hc_demos
    id: initial_hc
    title: "20 teleoperated demonstrations"
    n: 20
  - kind: counterbalanced
    id: main
    blocks:
      - id: hc_block
        condition: hc
        phases:
          - {kind: hc_demos, id: hc_demos, n: 40}
          - kind: questionnaire
            id: tlx_hc
            questionnaire: nasa_tlx
            items: [{type: nasa_tlx}]
      - id: rc_block
        condition: rc
        phases:
          - {kind: rc_iterations, id: rc_iterations, iterations: 2, n: 20}
          - kind: questionnaire
            id: tlx_rc
            questionnaire: nasa_tlx
            items: [{type: nasa_tlx}]
      - id: hg_block
        condition: hg
        phases:
          - kind: instructions
            id: hg_instructions
            text: |
              The robot now drives by itself. Hold the space bar (or a gamepad trigger or
              shoulder button) to take control when it goes wrong, steer with the arrow keys
              or the stick while you hold it, and release it to give control back.
          - {kind: hg_iterations, id: hg_iterations, iterations: 2, n: 20, speed: 1.0}
          - kind: questionnaire
            id: tlx_hg
            questionnaire: nasa_tlx
            items: [{type: nasa_tlx}]
  - kind: questionnaire
    id: final_questionnaire
    questionnaire: preferences
    items:
      - {type: likert, id: prefer_hc, text: "I preferred teleoperating the robot to labelling its videos.", anchors: ["strongly disagree", "strongly agree"]}
      - {type: likert, id: prefer_hg, text: "I preferred stepping in while the robot acted to labelling its videos.", anchors: ["strongly disagree", "strongly agree"]}
      - {type: likert, id: rc_confident, text: "I was confident my labels said what the robot should have done.", anchors: ["strongly disagree", "strongly agree"]}
      - {type: text, id: comments, text: "Any comments?"}
  - kind: train_evaluate
    id: train_evaluate
    at_demos: [20, 40, 60]
    conditions: [hc, rc, hg]
