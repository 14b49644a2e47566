"""The study domain: protocols, counterbalancing, and one module per feature of a study.

Layers, each importing only those below it (``tests/test_architecture.py`` checks this):

- the base: ``errors``, ``protocol``, ``counterbalance``, ``repository`` (queries) and
  ``world`` (the simulator as the study sees it);
- ``kernel/``: audit log and canonical JSON, the protocol-plan cache, the participant
  context and phase guard, slot counts, initial-state streams, step ingestion;
- ``training/``: the job queue, policy rows, training requests, weights files and the
  learning backends with their registry;
- ``progress`` (the phase machine), then the features: ``enrolment``, ``sessions``,
  ``consent``, ``questionnaires``, ``teleop``, ``rollouts``, ``labelling``, ``tasks`` (what to
  show now), ``status`` (read models);
- on top: ``worker`` (runs the queue's jobs), ``runtime`` (robot rollouts) and ``simulate``
  (synthetic participants).

Every function takes a SQLAlchemy session and never commits: the caller's unit of work
(:func:`lfd_study.db.unit_of_work`, or the web request's session dependency) commits, and
only then may a write be acknowledged to a browser. Functions validate everything before
they write, so an :class:`~lfd_study.study.errors.AppError` means nothing was written.
Idempotency: a resent step, label, answer or consent with the same payload is a duplicate;
a different payload under the same key raises :class:`~lfd_study.study.errors.Conflict`.
"""
