"""A training/evaluation worker in its own process, started next to the server by `demo`.

Training runs torch on the CPU; in a separate process it cannot hold the server's GIL, so
live teleoperation keeps its latency while a policy trains.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import threading
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--database-url", required=True)
    parser.add_argument("--backend", default="torch")
    parser.add_argument("--policy-dir", type=Path, default=Path("data") / "policies")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s worker %(levelname)s %(message)s")
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    try:
        import torch

        torch.set_num_threads(args.threads)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    from lfd_study.db.engine import make_engine, make_session_factory
    from lfd_study.study.backends import load_backend
    from lfd_study.study.jobs import WorkerContext, run_worker

    args.policy_dir.mkdir(parents=True, exist_ok=True)
    factory = make_session_factory(make_engine(args.database_url))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    ctx = WorkerContext(factory, load_backend(args.backend), args.policy_dir)
    run_worker(ctx, stop=stop, poll_s=0.3)


if __name__ == "__main__":
    main()
