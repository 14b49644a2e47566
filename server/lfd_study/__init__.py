"""lfd-study: run a human-supervisor study of robot Learning from Demonstration in a browser.

Reproduces the HC (human-centric, teleoperation) vs RC (robot-centric, DAgger) comparison of
Laskey et al., ICRA 2017, on a simulated singulation task.
"""

__version__ = "0.1.0"
