"""Learning from demonstration: datasets, the paper's CNN, training, evaluation, learners.

Nothing is imported here (the generic `loops` are used by torch-free experiments too);
import from the modules:

- `presets`: `CnnConfig`, `LinearConfig`, `get_preset("fast" | "paper" | "linear")`,
  `register_preset`; `FAST_PRESET_NOTES` records how `fast` was chosen.
- `dataset.Dataset`: uint8 {0, 1} observations, normalised controls, trajectory ids;
  `observations.dataset_from_states(...)` renders `SceneState`s into one.
- `training.train_policy(dataset, preset, seed=, progress=, threads=, device=,
  warm_start=)` → `CnnPolicy | LinearPolicy` (the study's worker runs it, see
  `lfd_study.study.worker`).
- `policies`: `CnnPolicy` / `LinearPolicy` (`predict`, `save`), `load_policy(path,
  expected_config=, expected_world=)` raising `PolicyMismatchError`.
- `observations.StatePolicy`: a trained policy behind the rollout loop's `Policy` face
  (`sim.rollout`: `reset`, `select_action(state)`, `select_actions(states)`).
- `evaluation`: `evaluate_policy(policy, world_config)` on the 30 held-out states
  (batched), `evaluate(policy, ...)` for any `sim.rollout.Policy`, `surrogate_loss_physical`.
- `singulation`: `SupervisorDemonstrator`, `PolicyRoller`, `SupervisorLabeller`,
  `CnnFitter`, `LinearFitter`, `TrainingStateStream` for `loops.learn_hc/learn_dagger`.
- `curves`: the offline HC-vs-RC learning curves behind `lfd-study learn-curve`.
"""
