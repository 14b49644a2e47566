# The pilot run online through a panel (Prolific here): the same five-minute protocol with
# a comprehension quiz after the instructions (two tries, then screened out), an attention
# item in the questionnaire, the device check's thresholds, the panel's completion codes
# and redirect, and the exclusion rules the analysis applies. docs/online.md walks through
# posting it.
name: online_pilot
version: "1"
title: "Online pilot: HC vs RC in five minutes"
settings:
  control_hz: 10
  horizon: 40
  control_bounds: {rotation_deg: 1.5, extension_cm: 1.0}
  playback_speed: 1.0
  allow_hc_redo: true
  max_hc_attempts: 2
  # Synthetic participants (`lfd-study simulate`) are the planning supervisor
  # (supervisors/scripted.py) seen through noise models. It re-plans in every state, so it
  # solves every benchmark pile and labels any state a robot reaches, "back off and go
  # around" included, as an attentive labeller could. The committed supervisor that never
  # retracts the arm (`learn-curve --supervisor committed`) cannot reach a pile behind the
  # gripper (it solves 0.63 of the current set's held-out piles) and strands a robot that
  # overshot one.
  # What each does to RC, without noise: docs/ablation.md.
  policy_preset: fast
  labelling: {min_fraction: 0.5}
  seed: 7
  device_check: {min_width: 900, min_height: 600, max_rtt_ms: 400, require_canvas: true}
completion:
  # Replace with the codes the panel gives the study (Prolific: Study → Completion paths).
  code: C1LFDPILOT
  screen_out_code: C1LFDSCREEN
  withdrawal_code: C1LFDRETURN
  redirect_url: "https://app.prolific.com/submissions/complete?cc={code}"
  redirect_delay_s: 8
exclusions:
  # Fixed before the first participant: state them in the preregistration.
  max_attention_failures: 0
  max_hidden_trajectories: 2
phases:
  - kind: consent
    id: consent
    version: "pilot-1"
    text: "This is a pilot session. Your inputs are stored under a pseudonymous code only."
  - kind: instructions
    id: instructions
    text: "Push one object 10 cm away from the others. Rotate the base and extend the arm."
  - kind: quiz
    id: comprehension
    max_attempts: 2
    questions:
      - id: goal
        text: "When does a demonstration succeed?"
        options:
          - "When every object is pushed off the table"
          - "When one object ends up at least 10 cm from all the others"
          - "When the arm touches every object once"
        correct: 1
      - id: controls
        text: "What do the controls move?"
        options:
          - "The objects directly"
          - "The base's rotation and the arm's extension"
        correct: 1
  - kind: watch_robot
    id: watch_robot
    n: 1
  - kind: practice_hc
    id: practice_hc
    n: 1
  - kind: practice_rc
    id: practice_rc
    n: 1
  - kind: hc_demos
    id: initial_hc
    n: 2
  - kind: counterbalanced
    id: main
    blocks:
      - id: hc_block
        condition: hc
        phases:
          - {kind: hc_demos, id: hc_demos, n: 2}
      - id: rc_block
        condition: rc
        phases:
          - {kind: rc_iterations, id: rc_iterations, iterations: 1, n: 2}
  - kind: questionnaire
    id: short_questionnaire
    questionnaire: pilot
    items:
      - {type: likert, id: ease, text: "The robot was easy to control.", anchors: ["strongly disagree", "strongly agree"]}
      - {type: likert, id: labelling_ease, text: "Labelling the robot's rollouts was easy.", anchors: ["strongly disagree", "strongly agree"]}
      - {type: likert, id: attention, text: "To show that you read the questions, choose 6 here.", attention_expected: 6}
  - kind: train_evaluate
    id: train_evaluate
    at_demos: [2, 4]
