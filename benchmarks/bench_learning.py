"""Learning benchmarks: training throughput, one 60-demo policy, batched evaluation, latency.

Every timing is the median of interleaved repeats (variants take turns, so a change in the
shared machine's load hits them alike), printed with its range and the load average:
SGD steps with the images prepared once (as `train_policy` does) against cast per batch;
evaluation batched, one by one through the tiled (batch-invariant) head, and one by one
with plain inference (the per-state baseline).

Measured at the `fast` and `paper` presets on whatever machine runs it (this project's is
a shared 2-core CPU). The paper preset (250 px) is meant for a GPU: on a CPU it trains a
reduced number of SGD steps and extrapolates the full policy's time from them, and it
evaluates a reduced horizon; the output says so wherever that happens.

    python benchmarks/bench_learning.py [--threads 2] [--demos 60] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.evaluation import evaluate
from lfd_study.learning.loops import Aggregate
from lfd_study.learning.network import Net6, init_net6, training_loss
from lfd_study.learning.observations import StatePolicy, render_observations
from lfd_study.learning.policies import CnnPolicy, LinearPolicy
from lfd_study.learning.presets import CnnConfig, get_preset
from lfd_study.learning.singulation import CnnFitter, SupervisorDemonstrator, TrainingStateStream
from lfd_study.learning.training import train_policy
from lfd_study.sim import WorldConfig, held_out_states
from lfd_study.sim.rollout import rollout, rollout_batch
from lfd_study.supervisors import ScriptedSupervisor

PAPER_TRAIN_STEPS = 3
PAPER_EVAL_HORIZON = 10


def interleaved(
    fns: dict[str, Callable[[], Any]], repeats: int
) -> tuple[dict[str, dict[str, float]], dict[str, Any]]:
    """Time each of `fns` `repeats` times, taking turns (A B C A B C …) so that a change in
    the machine's load hits every variant alike; per variant the median, min and max, and
    the 1-minute load average around the block. Returns (timings, last results)."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    results: dict[str, Any] = {}
    load_start = os.getloadavg()[0]
    for _ in range(repeats):
        for name, fn in fns.items():
            t = time.perf_counter()
            results[name] = fn()
            times[name].append(time.perf_counter() - t)
    load_end = os.getloadavg()[0]
    out = {
        name: {
            "median_s": statistics.median(v),
            "min_s": min(v),
            "max_s": max(v),
            "repeats": len(v),
            "load_1min_start": load_start,
            "load_1min_end": load_end,
        }
        for name, v in times.items()
    }
    return out, results


def sgd_steps(
    config: CnnConfig, data: Dataset, steps: int, *, prepared: bool
) -> Callable[[], None]:
    """`steps` SGD steps of the paper's minibatch on real frames, the images either cast
    and scaled once up front (what `train_policy` does) or per minibatch (what it did)."""
    generator = torch.Generator().manual_seed(0)
    net = Net6(config)
    init_net6(net, config, generator)
    optimiser = torch.optim.SGD(net.parameters(), lr=config.learning_rate, momentum=0.9)
    raw_x = torch.from_numpy(data.observations)
    x = net.prepare(raw_x) if prepared else raw_x
    y = torch.from_numpy(data.controls)
    forward = net.raw_prepared if prepared else net.raw
    batches = [torch.randint(len(data), (config.batch_size,), generator=generator)] * steps

    def run() -> None:
        for idx in batches:
            loss = training_loss(config, forward(x[idx]), y[idx])
            optimiser.zero_grad(set_to_none=True)
            loss.backward()  # type: ignore[no-untyped-call]
            optimiser.step()

    run()  # warm-up
    return run


def plain_policy(policy: CnnPolicy | LinearPolicy, config: WorldConfig) -> StatePolicy:
    """The same weights with plain inference (one GEMM per call, not fixed-shape tiles):
    the per-state baseline beside the tiled one-by-one path."""
    assert isinstance(policy, CnnPolicy)
    plain = CnnConfig(**{**policy.config.to_dict(), "batch_invariant": False})
    return StatePolicy(CnnPolicy(policy.net, plain, policy.metadata), config)


def latency_ms(policy: StatePolicy, states: list[Any], repeats: int) -> dict[str, float]:
    """Batch-1 inference: render + forward (`select_action`) and forward only (`predict`)."""
    predict_only = policy.policy.predict
    images = render_observations(states[:1], policy.config, policy.resolution)
    for _ in range(5):
        policy.select_action(states[0])
    act, predict = [], []
    for i in range(repeats):
        t = time.perf_counter()
        policy.select_action(states[i % len(states)])
        act.append(time.perf_counter() - t)
        t = time.perf_counter()
        predict_only(images)
        predict.append(time.perf_counter() - t)
    return {
        "act_median_ms": 1e3 * statistics.median(act),
        "predict_median_ms": 1e3 * statistics.median(predict),
    }


def _ratio(timings: dict[str, dict[str, float]], a: str, b: str) -> float:
    return timings[a]["median_s"] / timings[b]["median_s"]


def bench_preset(
    name: str, config: WorldConfig, aggregate: Aggregate[Any, Any], args: argparse.Namespace
) -> dict[str, Any]:
    preset = get_preset(name)
    assert isinstance(preset, CnnConfig)
    out: dict[str, Any] = {"preset": name, "resolution": preset.resolution}
    fitter = CnnFitter(config, preset)
    t = time.perf_counter()
    data = fitter.dataset(aggregate)
    out["render_seconds"] = time.perf_counter() - t
    out["frames"] = len(data)
    steps = 20 if name == "fast" else PAPER_TRAIN_STEPS
    sgd, _ = interleaved(
        {
            "prepared_once": sgd_steps(preset, data, steps, prepared=True),
            "cast_per_batch": sgd_steps(preset, data, steps, prepared=False),
        },
        args.repeats,
    )
    out["sgd"] = sgd
    out["train_samples_per_s"] = steps * preset.batch_size / sgd["prepared_once"]["median_s"]
    out["sgd_cast_per_batch_over_prepared"] = _ratio(sgd, "cast_per_batch", "prepared_once")

    if name == "paper":
        steps_per_epoch = math.ceil(0.9 * len(data) / preset.batch_size)
        reduced = CnnConfig(**{**preset.to_dict(), "max_steps": PAPER_TRAIN_STEPS})
        policy = train_policy(data, reduced, seed=0)
        out["train_note"] = (
            f"extrapolated from {steps} timed SGD steps to {preset.max_epochs} epochs x "
            f"{steps_per_epoch} steps"
        )
        out["train_60_demos_seconds_extrapolated"] = (
            preset.max_epochs * steps_per_epoch * preset.batch_size / out["train_samples_per_s"]
        )
        horizon = PAPER_EVAL_HORIZON
    else:
        trained: dict[str, Any] = {}

        def train() -> None:
            trained["policy"] = train_policy(data, preset, seed=0)

        timing, _ = interleaved({"train_policy": train}, args.train_repeats)
        out["train_60_demos"] = timing["train_policy"]
        policy = trained["policy"]
        out["train_epochs"] = policy.metadata.epochs
        horizon = config.horizon

    tiled = StatePolicy(policy, config)
    plain = plain_policy(policy, config)
    states = held_out_states(config)
    evals, results = interleaved(
        {
            "batched": lambda: evaluate(tiled, config, states, horizon=horizon),
            "one_by_one_tiled": lambda: evaluate(
                tiled, config, states, batched=False, horizon=horizon
            ),
            "one_by_one_plain": lambda: evaluate(
                plain, config, states, batched=False, horizon=horizon
            ),
        },
        args.repeats,
    )
    out["eval_horizon"] = horizon
    if horizon != config.horizon:
        out["eval_note"] = f"reduced: horizon {horizon} instead of {config.horizon}"
    out["eval"] = evals
    out["eval_speedup"] = _ratio(evals, "one_by_one_tiled", "batched")
    out["eval_tiled_over_plain"] = _ratio(evals, "one_by_one_tiled", "one_by_one_plain")
    out["eval_identical"] = results["batched"] == results["one_by_one_tiled"]
    out["eval_plain_identical"] = results["batched"] == results["one_by_one_plain"]
    out["eval_success_rate"] = results["batched"].success_rate
    out["eval_steps"] = sum(r.steps for r in results["batched"].results)

    # The worst case: every state rolled out for the whole horizon (no stop at success),
    # so the batch stays full and each mode runs 30 x horizon world steps.
    def full(policy: StatePolicy, batched: bool) -> list[tuple[int | None, bytes]]:
        if batched:
            rollouts = rollout_batch(policy, config, states, horizon=horizon, stop_on_success=False)
        else:
            rollouts = [
                rollout(policy, config, s, horizon=horizon, stop_on_success=False) for s in states
            ]
        return [(r.success_step, r.controls.tobytes()) for r in rollouts]

    fulls, full_results = interleaved(
        {
            "batched": lambda: full(tiled, True),
            "one_by_one_tiled": lambda: full(tiled, False),
            "one_by_one_plain": lambda: full(plain, False),
        },
        max(1, args.repeats // 2),
    )
    out["eval_full_horizon"] = fulls
    out["eval_full_horizon_speedup"] = _ratio(fulls, "one_by_one_tiled", "batched")
    out["eval_full_horizon_tiled_over_plain"] = _ratio(
        fulls, "one_by_one_tiled", "one_by_one_plain"
    )
    out["eval_full_horizon_identical"] = full_results["batched"] == full_results["one_by_one_tiled"]
    out.update(latency_ms(tiled, states, 200 if name == "fast" else 20))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (1: the 2 cores are shared)"
    )
    parser.add_argument("--demos", type=int, default=60)
    parser.add_argument(
        "--repeats", type=int, default=5, help="interleaved repeats of each timed variant"
    )
    parser.add_argument(
        "--train-repeats", type=int, default=3, help="repeats of the 60-demo fast training"
    )
    parser.add_argument("--presets", default="fast,paper")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    config = WorldConfig()
    t = time.perf_counter()
    demonstrator = SupervisorDemonstrator(
        config, ScriptedSupervisor(config), TrainingStateStream(config, 0)
    )
    demos = demonstrator.demonstrate(args.demos, np.random.default_rng(0))
    report: dict[str, Any] = {
        "machine": {
            "torch_threads": args.threads,
            "device": "cpu",
            "cpu_count": os.cpu_count(),
            "torch": torch.__version__,
            "load_average_1min_at_start": os.getloadavg()[0],
        },
        "demos": args.demos,
        "demo_seconds": time.perf_counter() - t,
        "presets": [],
    }
    for name in args.presets.split(","):
        report["presets"].append(bench_preset(name, config, Aggregate(list(demos)), args))
        if not args.json:
            _print_preset(report["presets"][-1])
    report["machine"]["load_average_1min_at_end"] = os.getloadavg()[0]
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        machine = report["machine"]
        print(
            f"({args.demos} supervisor demos generated in {report['demo_seconds']:.1f} s; "
            f"{machine['cpu_count']} CPUs, {args.threads} torch threads, 1-min load average "
            f"{machine['load_average_1min_at_start']:.1f} at start, "
            f"{machine['load_average_1min_at_end']:.1f} at end: a shared machine's timings "
            "scale with its load)"
        )
    return 0


def _med(row: dict[str, float]) -> str:
    return (
        f"{row['median_s']:7.2f} s (median of {row['repeats']}, "
        f"{row['min_s']:.2f}-{row['max_s']:.2f}; load {row['load_1min_start']:.1f}"
        f"->{row['load_1min_end']:.1f})"
    )


def _print_preset(row: dict[str, Any]) -> None:
    print(f"== preset {row['preset']} ({row['resolution']} px, {row['frames']} frames) ==")
    sgd = row["sgd"]
    print(
        f"  SGD steps, images prepared once {_med(sgd['prepared_once'])}; cast per batch "
        f"{_med(sgd['cast_per_batch'])} -> {row['sgd_cast_per_batch_over_prepared']:.2f}x"
    )
    print(f"  training throughput        {row['train_samples_per_s']:9.0f} samples/s")
    if "train_60_demos" in row:
        print(
            f"  train one 60-demo policy   {_med(row['train_60_demos'])} "
            f"({row['train_epochs']} epochs)"
        )
    else:
        print(
            f"  train one 60-demo policy   {row['train_60_demos_seconds_extrapolated']:9.1f} s "
            f"EXTRAPOLATED ({row['train_note']})"
        )
    note = f" ({row['eval_note']})" if "eval_note" in row else ""
    for key, label in (("eval", "stop at success"), ("eval_full_horizon", "all steps")):
        e = row[key]
        print(f"  evaluate 30 held-out, {label}{note}:")
        print(f"    batched                  {_med(e['batched'])}")
        print(f"    one by one, tiled        {_med(e['one_by_one_tiled'])}")
        print(f"    one by one, plain        {_med(e['one_by_one_plain'])}")
        speedup = row[f"{key}_speedup"]
        over = row[f"{key}_tiled_over_plain"]
        print(
            f"    one-by-one tiled / batched {speedup:.2f}x, tiled / plain {over:.2f}x, "
            f"batched == one-by-one tiled: {row[f'{key}_identical']}"
        )
    print(
        f"  batch-1 inference          {row['act_median_ms']:9.2f} ms render+forward, "
        f"{row['predict_median_ms']:.2f} ms forward"
    )


if __name__ == "__main__":
    sys.exit(main())
