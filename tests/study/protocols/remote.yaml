# An online study's checks in the fewest phases: consent, a comprehension quiz (two tries),
# a counterbalanced pair of blocks (a questionnaire with an attention item; a practice
# demonstration short enough for a browser test), and the panel's completion codes.
name: remote
version: "1"
title: "Remote test protocol"
settings:
  control_hz: 10
  horizon: 25
  policy_preset: fast
  seed: 5
  device_check: {min_width: 320, min_height: 240, max_rtt_ms: 5000}
completion:
  code: DONE123
  screen_out_code: SCREEN9
  withdrawal_code: WITHDRAW7
  redirect_url: "https://panel.example/complete?cc={code}&pid={PROLIFIC_PID}"
  redirect_delay_s: 2
exclusions: {max_attention_failures: 0, max_hidden_trajectories: 0}
phases:
  - {kind: consent, id: consent, version: "r1", text: "Remote consent text, version r1."}
  - kind: quiz
    id: quiz
    max_attempts: 2
    questions:
      - id: goal
        text: "What is the robot's task?"
        options: ["Stack the objects", "Separate one object from the pile"]
        correct: 1
  - kind: counterbalanced
    id: main
    blocks:
      - id: survey
        phases:
          - kind: questionnaire
            id: q_survey
            questionnaire: survey
            items:
              - {type: likert, id: care, text: "To show you read this, select 2.", attention_expected: 2}
      - id: drive
        phases: [{kind: practice_hc, id: practice, n: 1}]
