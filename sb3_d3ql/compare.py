"""``sb3-d3ql baselines`` (and, later, ``evaluate``): tables of the UAV metrics."""

from __future__ import annotations

import argparse

from envs import UAVConfig, evaluate, fixed_speed_policies


def baselines_main(argv: list[str]) -> int:
    """Print the fixed-speed baselines' metrics on one scenario."""
    parser = argparse.ArgumentParser(prog="sb3-d3ql baselines")
    parser.add_argument("--scenario", default="M_S", help="M_S, M_T1 or M_T2")
    parser.add_argument("--n-slots", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    config = UAVConfig.scenario(args.scenario)
    print("| policy | avg reward/slot | throughput (pkt/slot) | energy/slot | forced returns |")
    print("|---|---|---|---|---|")
    for name, policy in fixed_speed_policies(config).items():
        r = evaluate(policy, config, n_slots=args.n_slots, seed=args.seed)
        print(
            f"| {name} speed | {r.average_reward:.4f} | {r.throughput:.4f} | "
            f"{r.energy_per_slot:.4f} | {r.forced_returns} |"
        )
    return 0
