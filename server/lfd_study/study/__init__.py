"""The study: protocols, counterbalancing, the engine that walks participants through a
protocol, and the training/evaluation job queue. Entry point for the web layer:
:mod:`lfd_study.study.engine`."""
