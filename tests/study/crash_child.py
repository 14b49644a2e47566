"""Child process of the crash tests: records a trajectory, acknowledging each committed batch.

Prints ``ACK <highest t>`` only after the batch's transaction has committed, exactly as the
web layer acknowledges to a browser; the parent SIGKILLs this process at a random moment.
"""

from __future__ import annotations

import sys
import time

from lfd_study.db import make_engine, make_session_factory, unit_of_work
from lfd_study.study.kernel.steps import StepIn, record_steps
from lfd_study.study.teleop import start_trajectory

BATCH = 2


def main() -> None:
    url, participant_id, phase_index, pause = (
        sys.argv[1],
        int(sys.argv[2]),
        int(sys.argv[3]),
        float(sys.argv[4]),
    )
    factory = make_session_factory(make_engine(url))
    with unit_of_work(factory) as s:
        info = start_trajectory(s, participant_id, phase_index)
    print(f"TRAJECTORY {info.trajectory_id}", flush=True)
    t = info.next_t
    while t <= 40:
        steps = [
            StepIn(
                t=t + i,
                state={"step": t + i, "robot": {"rotation": 0.01 * (t + i)}, "objects": []},
                control=(0.5, -0.25),
                raw_input={"axes": [0.5, -0.25]},
            )
            for i in range(BATCH)
        ]
        with unit_of_work(factory) as s:
            ack = record_steps(s, info.trajectory_id, steps)
        print(f"ACK {ack.highest_t}", flush=True)
        t = ack.highest_t + 1
        time.sleep(pause)


if __name__ == "__main__":
    main()
