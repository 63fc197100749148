"""D3QL against SB3's DQN on CartPole-v1 with rl-zoo3's tuned DQN hyperparameters.

The hyperparameters are read from ``rl_zoo3/hyperparams/dqn.yml`` (site-packages), entry
``CartPole-v1``, and given unchanged to both algorithms (``policy_kwargs`` included: D3QL reads
``net_arch`` as its shared layers, with linear value/advantage streams). Each (algorithm, seed)
is trained for the same budget, then evaluated deterministically on ``--eval-episodes``
episodes of a separately seeded env. Prints a Markdown table of the mean evaluation return.

Usage::

    python benchmarks/cartpole.py [--seeds 0 1 2 3 4] [--timesteps N] [--n-jobs 2] [--out FILE]

``--timesteps`` defaults to the file's ``n_timesteps`` (5e4). ``--out`` also writes the
settings and the table (not the wall time) to a Markdown file.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import gymnasium as gym
import rl_zoo3
import torch as th
import yaml
from stable_baselines3 import DQN
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from sb3_d3ql import D3QL, zoo
from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.experiments.options import add_n_jobs
from sb3_d3ql.experiments.runners import EVAL_SEED_OFFSET

ENV_ID = "CartPole-v1"
ALGORITHMS = {"DQN": DQN, "D3QL": D3QL}


def zoo_hyperparameters(env_id: str = ENV_ID) -> dict:
    """rl-zoo3's tuned DQN hyperparameters for ``env_id`` (``policy_kwargs`` evaluated)."""
    path = Path(rl_zoo3.__file__).parent / "hyperparams" / "dqn.yml"
    hyperparams = dict(yaml.safe_load(path.read_text())[env_id])
    if "policy_kwargs" in hyperparams:
        hyperparams["policy_kwargs"] = zoo.policy_kwargs(hyperparams["policy_kwargs"])
    return hyperparams


def run(algo_name: str, seed: int, timesteps: int, eval_episodes: int) -> tuple[str, int, float]:
    th.set_num_threads(1)
    hyperparams = zoo_hyperparameters()
    hyperparams.pop("n_timesteps")
    policy = hyperparams.pop("policy")
    model = ALGORITHMS[algo_name](policy, ENV_ID, seed=seed, device="cpu", **hyperparams)
    model.learn(timesteps)
    eval_env = Monitor(gym.make(ENV_ID))
    eval_env.reset(seed=EVAL_SEED_OFFSET + seed)
    mean_return, _ = evaluate_policy(model, eval_env, n_eval_episodes=eval_episodes)
    return algo_name, seed, float(mean_return)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--timesteps", type=int, default=None, help="default: rl-zoo3's")
    parser.add_argument("--eval-episodes", type=int, default=10)
    add_n_jobs(parser, default=1)
    parser.add_argument("--out", type=Path, help="also write the settings and table here")
    args = parser.parse_args(argv)
    timesteps = args.timesteps or int(zoo_hyperparameters()["n_timesteps"])
    print(f"{ENV_ID}, rl-zoo3 DQN hyperparameters: {zoo_hyperparameters()}")
    print(f"budget {timesteps} steps, seeds {args.seeds}, {args.eval_episodes} eval episodes")

    start = time.perf_counter()
    # interleaved: DQN and D3QL of each seed side by side
    jobs = [(name, seed) for seed in args.seeds for name in ALGORITHMS]
    with ProcessPoolExecutor(max_workers=args.n_jobs) as pool:
        futures = [pool.submit(run, n, s, timesteps, args.eval_episodes) for n, s in jobs]
        results = [f.result() for f in futures]
    returns: dict[str, dict[int, float]] = {name: {} for name in ALGORITHMS}
    for name, seed, mean_return in results:
        returns[name][seed] = mean_return

    seeds_header = " | ".join(f"seed {s}" for s in args.seeds)
    lines = [f"| algorithm | mean ± std | {seeds_header} |", "|---|---|" + "---|" * len(args.seeds)]
    for name, by_seed in returns.items():
        values = [by_seed[s] for s in args.seeds]
        std = statistics.stdev(values) if len(values) > 1 else 0.0
        cells = " | ".join(f"{v:.1f}" for v in values)
        lines.append(f"| {name} | {statistics.mean(values):.1f} ± {std:.1f} | {cells} |")
    table = "\n".join(lines)
    print("\n" + table)
    print(f"\n({time.perf_counter() - start:.0f} s wall)")
    if args.out is not None:
        settings = (
            f"{ENV_ID}, rl-zoo3 DQN hyperparameters for both algorithms: "
            f"{zoo_hyperparameters()}; budget {timesteps} steps; mean return of "
            f"{args.eval_episodes} deterministic evaluation episodes per seed.\n\n"
        )
        command = " ".join(["python benchmarks/cartpole.py", *(argv or sys.argv[1:])])
        atomic_write_text(args.out, f"`{command}`\n\n" + settings + table + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
