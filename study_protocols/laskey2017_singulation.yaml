# The user study of Laskey et al., ICRA 2017, Section IV-C ("Real-World Problem").
# From the paper: participants watch a trained robot, practise 5 RC and 5 HC
# demonstrations, give 20 teleoperated demonstrations, then 40 HC demonstrations and 40 RC
# labelled rollouts (K = 2 iterations × 20) in a counterbalanced order; policies are
# evaluated at 20, 40 and 60 demonstrations on 30 held-out initial states.
# NOT from the paper: the NASA-TLX after each block and the final preference questionnaire
# are this product's additions (the paper reports no questionnaire); drop those phases to
# run the paper's protocol exactly.
# Synthetic participants (`lfd-study simulate`) are the scripted planning supervisor
# (supervisors/scripted.py, the one that labels any state, as RC needs) seen through
# supervisors/participants.py: zero-mean per-axis teleoperation noise with a reaction
# delay, and noisier, lagged retroactive labels, defaults calibrated to the paper's
# consistency pair (Pearson 0.60 rotation, 0.22 translation); `lfd-study calibrate` fits
# them to a lab's own consistency study, and `simulate --null` runs the null beside.
name: laskey2017_singulation
version: "1"
title: "Teaching a robot to singulate: HC vs RC sampling"
description: >
  Replication of the 10-participant pilot study comparing human-centric (teleoperated)
  and robot-centric (retroactively labelled, DAgger) demonstration collection.
settings:
  control_hz: 10
  horizon: 100
  control_bounds: {rotation_deg: 1.5, extension_cm: 1.0}
  playback_speed: 0.5
  allow_hc_redo: false
  max_hc_attempts: 1
  # Synthetic participants (`lfd-study simulate`) are the planning supervisor
  # (supervisors/scripted.py) seen through noise models. It re-plans in every state, so it
  # solves every benchmark pile and labels any state a robot reaches, "back off and go
  # around" included, as an attentive labeller could. The committed supervisor that never
  # retracts the arm (`learn-curve --supervisor committed`) cannot reach a pile behind the
  # gripper (it solves 0.63 of the current set's held-out piles) and strands a robot that
  # overshot one.
  # What each does to RC, without noise: docs/ablation.md.
  policy_preset: fast
  evaluation_set: held_out_30
  labelling: {min_fraction: 1.0}
  seed: 2017
phases:
  - kind: consent
    id: consent
    version: "2017-01"
    text: |
      You are invited to take part in a study on how people teach robots. You will control
      a simulated robot arm with a gamepad or keyboard and label videos of the robot. The
      session takes about two hours. We record your controls and labels under a pseudonymous
      code; we do not record your name, e-mail or IP address. You may stop at any time.
  - kind: instructions
    id: instructions
    text: |
      The robot must singulate: push one object at least 10 cm away from all the others.
      It can rotate its base (±1.5° per step) and extend its arm (±1 cm per step).
  - kind: watch_robot
    id: watch_robot
    n: 1
  - kind: practice_rc
    id: practice_rc
    n: 5
  - kind: practice_hc
    id: practice_hc
    n: 5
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
  - kind: questionnaire
    id: final_questionnaire
    questionnaire: preferences
    items:
      - {type: likert, id: prefer_hc, text: "I preferred teleoperating the robot to labelling its videos.", anchors: ["strongly disagree", "strongly agree"]}
      - {type: likert, id: rc_confident, text: "I was confident my labels said what the robot should have done.", anchors: ["strongly disagree", "strongly agree"]}
      - {type: text, id: comments, text: "Any comments?"}
  - kind: train_evaluate
    id: train_evaluate
    at_demos: [20, 40, 60]
    conditions: [hc, rc]
