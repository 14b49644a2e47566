"""The paper's simulation experiments, run through the product's own HC and RC loops.

Each module reproduces one claim of Laskey et al. (ICRA 2017) with a synthetic supervisor
answering `lfd_study.learning.loops`' interfaces: `gridworld` (IV-A, policy
expressiveness), `pointmass` (IV-B, RC fails to converge when rollouts reach a region with
other dynamics) and `dag` (V, the counter-example where RC locks onto the wrong policy).
Reproducing the figures with `learn_hc`/`learn_dagger` themselves is the test that those
loops are right; `common` holds the statistics, CSV and progress plumbing they share and
`plotting` the figures.
"""
