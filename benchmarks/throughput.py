"""Training throughput of D3QL against SB3's DQN on ``UAVDataCollection-v0``.

Both algorithms get the same hidden layers (``net_arch=[64, 64]``: DQN's MLP, D3QL's shared
trunk with linear value/advantage heads) and the same hyperparameters. Runs are interleaved
(DQN, D3QL, D3QL, DQN, ...) so that load from other processes hits both alike; each run is
``model.learn(steps)`` from a fresh model, timed with ``time.perf_counter``.

Usage::

    python benchmarks/throughput.py [--steps 4000] [--rounds 3] [--train-freq 1 4]

Prints the median environment steps per second of each and the ratio D3QL / DQN (target >= 0.9).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch as th
from stable_baselines3 import DQN

import envs  # (importing it registers the env ids)
from sb3_d3ql import D3QL

ENV_ID = envs.SOURCE_ENV_ID


def hyperparameters(train_freq: int) -> dict:
    return dict(
        learning_rate=1e-4,
        buffer_size=100_000,
        learning_starts=100,
        batch_size=32,
        gamma=0.99,
        train_freq=train_freq,
        gradient_steps=1,
        target_update_interval=1000,
        policy_kwargs=dict(net_arch=[64, 64]),
        device="cpu",
        seed=0,
    )


def steps_per_second(algo: type[DQN], train_freq: int, steps: int) -> float:
    model = algo("MlpPolicy", ENV_ID, **hyperparameters(train_freq))
    start = time.perf_counter()
    model.learn(steps)
    return steps / (time.perf_counter() - start)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000, help="env steps per run")
    parser.add_argument("--rounds", type=int, default=3, help="runs of each algorithm")
    parser.add_argument("--train-freq", type=int, nargs="+", default=[1, 4])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (small nets: 1)")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)

    print(
        f"{ENV_ID}, {args.steps} steps per run, {args.rounds} rounds, torch threads {args.threads}"
    )
    print("| train_freq | DQN steps/s | D3QL steps/s | D3QL / DQN |")
    print("|---|---|---|---|")
    ratios = []
    for train_freq in args.train_freq:
        rates: dict[type, list[float]] = {DQN: [], D3QL: []}
        for round_ in range(args.rounds):
            order = (DQN, D3QL) if round_ % 2 == 0 else (D3QL, DQN)
            for algo in order:
                rates[algo].append(steps_per_second(algo, train_freq, args.steps))
        dqn, d3ql = statistics.median(rates[DQN]), statistics.median(rates[D3QL])
        ratios.append(d3ql / dqn)
        print(f"| {train_freq} | {dqn:.0f} | {d3ql:.0f} | {d3ql / dqn:.3f} |", flush=True)
    print(f"min ratio {min(ratios):.3f} (target >= 0.9)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
