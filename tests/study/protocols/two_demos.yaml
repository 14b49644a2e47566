# Consent, then two HC demonstrations: the smallest study a stored trajectory needs, for
# tests of what is stored and shown about one (exports, the dashboard's participant page).
name: two_demos
version: "1"
title: "Two demonstrations"
settings: {control_hz: 10, horizon: 50, allow_hc_redo: false, max_hc_attempts: 1}
phases:
  - {kind: consent, id: consent, version: "t2", text: "test"}
  - {kind: hc_demos, id: demos, n: 2}
