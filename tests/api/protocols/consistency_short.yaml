# laskey2017_consistency.yaml with short episodes, for the API tests.
name: consistency_short
version: "1"
title: "Consistency (short, for tests)"
settings:
  control_hz: 10
  horizon: 12
  allow_hc_redo: false
  max_hc_attempts: 1
  labelling: {min_fraction: 1.0}
  seed: 5
phases:
  - {kind: consent, id: consent, version: "t1", text: "test"}
  - {kind: consistency_teleop, id: consistency_teleop, n: 2}
  - {kind: consistency_relabel, id: consistency_relabel, source: consistency_teleop}
  - kind: questionnaire
    id: final_questionnaire
    questionnaire: consistency
    items:
      - {type: likert, id: relabel_difficulty, text: "Matching my own controls was easy."}
      - {type: nasa_tlx}
