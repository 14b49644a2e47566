"""Learning benchmarks: training throughput, one 60-demo policy, batched evaluation, latency.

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
from typing import Any

import numpy as np
import torch

from lfd_study.learning.dataset import Dataset
from lfd_study.learning.evaluation import evaluate
from lfd_study.learning.loops import Aggregate
from lfd_study.learning.network import Net6, init_net6, surrogate_loss
from lfd_study.learning.observations import StatePolicy, render_observations
from lfd_study.learning.presets import CnnConfig, get_preset
from lfd_study.learning.singulation import CnnFitter, SupervisorDemonstrator, TrainingStateStream
from lfd_study.learning.training import train_policy
from lfd_study.sim import WorldConfig, held_out_states
from lfd_study.sim.rollout import rollout, rollout_batch
from lfd_study.supervisors import ScriptedSupervisor

PAPER_TRAIN_STEPS = 3
PAPER_EVAL_HORIZON = 10


def samples_per_second(config: CnnConfig, data: Dataset, steps: int) -> float:
    """SGD steps of the paper's minibatch (200) on real frames, after one warm-up step."""
    generator = torch.Generator().manual_seed(0)
    net = Net6(config)
    init_net6(net, config, generator)
    optimiser = torch.optim.SGD(net.parameters(), lr=config.learning_rate, momentum=0.9)
    x = torch.from_numpy(data.observations)
    y = torch.from_numpy(data.controls)
    batches = [torch.randint(len(data), (config.batch_size,), generator=generator)]
    batches += [torch.randint(len(data), (config.batch_size,), generator=generator)] * steps

    def step(idx: torch.Tensor) -> None:
        loss = surrogate_loss(net(x[idx]), y[idx])
        optimiser.zero_grad()
        loss.backward()  # type: ignore[no-untyped-call]
        optimiser.step()

    step(batches[0])
    started = time.perf_counter()
    for idx in batches[1:]:
        step(idx)
    return steps * config.batch_size / (time.perf_counter() - started)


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
    out["train_samples_per_s"] = samples_per_second(preset, data, steps)

    if name == "paper":
        reduced = CnnConfig(**{**preset.to_dict(), "max_steps": PAPER_TRAIN_STEPS})
        t = time.perf_counter()
        policy = train_policy(data, reduced, seed=0)
        seconds = time.perf_counter() - t
        steps_per_epoch = math.ceil(0.9 * len(data) / preset.batch_size)
        out["train_note"] = (
            f"reduced: {PAPER_TRAIN_STEPS} SGD steps timed; the full policy's time is "
            f"extrapolated to {preset.max_epochs} epochs x {steps_per_epoch} steps"
        )
        out["train_seconds_reduced"] = seconds
        out["train_60_demos_seconds_extrapolated"] = (
            preset.max_epochs * steps_per_epoch * preset.batch_size / out["train_samples_per_s"]
        )
        horizon = PAPER_EVAL_HORIZON
    else:
        t = time.perf_counter()
        policy = train_policy(data, preset, seed=0)
        out["train_60_demos_seconds"] = time.perf_counter() - t
        out["train_epochs"] = policy.metadata.epochs
        horizon = config.horizon

    state_policy = StatePolicy(policy, config)
    states = held_out_states(config)
    timings = {}
    results = {}
    for mode in ("batched", "one_by_one"):
        t = time.perf_counter()
        results[mode] = evaluate(
            state_policy, config, states, batched=mode == "batched", horizon=horizon
        )
        timings[mode] = time.perf_counter() - t
    out["eval_horizon"] = horizon
    if horizon != config.horizon:
        out["eval_note"] = f"reduced: horizon {horizon} instead of {config.horizon}"
    out["eval_batched_seconds"] = timings["batched"]
    out["eval_one_by_one_seconds"] = timings["one_by_one"]
    out["eval_speedup"] = timings["one_by_one"] / timings["batched"]
    out["eval_identical"] = results["batched"] == results["one_by_one"]
    out["eval_success_rate"] = results["batched"].success_rate
    out["eval_steps"] = sum(r.steps for r in results["batched"].results)
    # The worst case: every state rolled out for the whole horizon (no stop at success),
    # so the batch stays full and each mode runs 30 x horizon world steps.
    full = {}
    for mode in ("batched", "one_by_one"):
        t = time.perf_counter()
        if mode == "batched":
            rollouts = rollout_batch(
                state_policy, config, states, horizon=horizon, stop_on_success=False
            )
        else:
            rollouts = [
                rollout(state_policy, config, s, horizon=horizon, stop_on_success=False)
                for s in states
            ]
        timings[f"full_{mode}"] = time.perf_counter() - t
        full[mode] = [(r.success_step, r.controls.tobytes()) for r in rollouts]
    out["eval_full_horizon_batched_seconds"] = timings["full_batched"]
    out["eval_full_horizon_one_by_one_seconds"] = timings["full_one_by_one"]
    out["eval_full_horizon_speedup"] = timings["full_one_by_one"] / timings["full_batched"]
    out["eval_full_horizon_identical"] = full["batched"] == full["one_by_one"]
    out.update(latency_ms(state_policy, states, 200 if name == "fast" else 20))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (1: the 2 cores are shared)"
    )
    parser.add_argument("--demos", type=int, default=60)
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


def _print_preset(row: dict[str, Any]) -> None:
    print(f"== preset {row['preset']} ({row['resolution']} px, {row['frames']} frames) ==")
    print(f"  training throughput        {row['train_samples_per_s']:9.0f} samples/s")
    if "train_60_demos_seconds" in row:
        print(
            f"  train one 60-demo policy   {row['train_60_demos_seconds']:9.1f} s "
            f"({row['train_epochs']} epochs)"
        )
    else:
        print(
            f"  train one 60-demo policy   {row['train_60_demos_seconds_extrapolated']:9.1f} s "
            f"EXTRAPOLATED ({row['train_note']})"
        )
    note = f" ({row['eval_note']})" if "eval_note" in row else ""
    print(
        f"  evaluate 30 held-out       {row['eval_batched_seconds']:9.2f} s batched, "
        f"{row['eval_one_by_one_seconds']:.2f} s one by one -> {row['eval_speedup']:.2f}x, "
        f"identical: {row['eval_identical']}, {row['eval_steps']} steps{note}"
    )
    print(
        f"  ... all {row['eval_horizon']} steps each "
        f"{row['eval_full_horizon_batched_seconds']:6.2f} s batched, "
        f"{row['eval_full_horizon_one_by_one_seconds']:.2f} s one by one -> "
        f"{row['eval_full_horizon_speedup']:.2f}x, "
        f"identical: {row['eval_full_horizon_identical']} (no stop at success)"
    )
    print(
        f"  batch-1 inference          {row['act_median_ms']:9.2f} ms render+forward, "
        f"{row['predict_median_ms']:.2f} ms forward"
    )


if __name__ == "__main__":
    sys.exit(main())
