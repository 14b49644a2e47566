# The consistency post-study of Laskey et al., ICRA 2017 (Section IV-D, "Human
# Supervision"): 5 teleoperated demonstrations, then the participant relabels those same
# demonstrations retroactively in the RC interface, so that retroactive labels can be
# compared with the controls actually teleoperated (Pearson r per degree of freedom).
# `lfd-study calibrate --study N` fits the synthetic participants' teleoperation and
# retroactive-label models (supervisors/participants.py) to a study run with this file,
# taking the scripted supervisor's label of each stored state as the participant's intent.
# The practice demonstration and the final question are this product's additions.
name: laskey2017_consistency
version: "1"
title: "Do retroactive labels match your own teleoperation?"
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
  labelling: {min_fraction: 1.0}
  seed: 2018
phases:
  - kind: consent
    id: consent
    version: "2017-01"
    text: |
      You will teleoperate a simulated robot five times and then label recordings of your
      own demonstrations. We record your controls and labels under a pseudonymous code only.
  - kind: instructions
    id: instructions
    text: |
      First teleoperate five demonstrations. Afterwards you will see each of them again:
      for every frame, drag the control you were giving at that moment.
  - kind: practice_hc
    id: practice_hc
    n: 1
  - kind: consistency_teleop
    id: consistency_teleop
    n: 5
  - kind: consistency_relabel
    id: consistency_relabel
    source: consistency_teleop
  - kind: questionnaire
    id: final_questionnaire
    questionnaire: consistency
    items:
      - {type: likert, id: relabel_difficulty, text: "Matching my own controls retroactively was easy.", anchors: ["strongly disagree", "strongly agree"]}
