"""lfd-study: run a human-supervisor study of robot Learning from Demonstration in a browser.

Reproduces the HC (human-centric, teleoperation) vs RC (robot-centric, DAgger) comparison of
Laskey et al., ICRA 2017, on a simulated singulation task.

Importing the package registers the Gymnasium env ``lfd_study/Singulation-v0`` (by a string
entry point: the simulator itself is imported only when the env is made), so
``import gymnasium, lfd_study; gymnasium.make("lfd_study/Singulation-v0", obs_type=...)``
works without importing ``lfd_study.sim`` first.
"""

import gymnasium as _gym

__version__ = "0.1.0"

ENV_ID = "lfd_study/Singulation-v0"
#: `sim.config.WorldConfig().horizon`, written out so registering imports no simulator
#: (tests/sim/test_env.py checks that the two agree).
ENV_MAX_EPISODE_STEPS = 100

if ENV_ID not in _gym.registry:
    _gym.register(
        id=ENV_ID,
        entry_point="lfd_study.sim.env:SingulationEnv",
        max_episode_steps=ENV_MAX_EPISODE_STEPS,
    )
