"""How long a discount horizon each UAV setting needs: the exact gamma-discounted optimum, scored
by the average reward per slot (eq. 5), over the average-reward optimum.

A learner that converges to its discounted fixed point can do no better than the discounted
optimum of its ``gamma``. For each setting (a scenario, or ``M_S`` with one sweep parameter
changed) and each ``gamma``, ``envs.solve(config, "discounted", gamma=gamma).policy_gain()``
over ``envs.solve(config).gain``. One row per (setting, gamma) in ``--out``/discount_horizon.csv
and a Markdown table in discount_horizon.md.

Run: ``python benchmarks/discount_horizon.py --settings M_S M_T1 M_T2 t_b=30 t_b=40 p3=0.1
p3=0.25 v_r=3 v_r=4 E=200 E=550 E=800 --gammas 0.99 0.995 0.998 0.999 --out docs/results``
(exact solves, one core, about 10 minutes for these 12 settings).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from envs import UAVConfig, solve
from sb3_d3ql.experiments import exact_ratios

HEADER = (
    "## The exact gamma-discounted optimum over the average-reward optimum\n\n"
    'Each cell: `envs.solve(config, "discounted", gamma=gamma).policy_gain()` over '
    "`envs.solve(config).gain` (`benchmarks/discount_horizon.py`; rows in "
    "`discount_horizon.csv`).\n\n"
)


def policy_gain(config: UAVConfig, gamma: float) -> float:
    """Reward per slot (eq. 5) of the exact ``gamma``-discounted optimum."""
    return float(solve(config, "discounted", gamma=gamma).policy_gain())


def rows(settings: list[str], gammas: list[float]) -> list[dict[str, object]]:
    return exact_ratios.ratio_rows(settings, gammas, "gamma", "policy_gain", policy_gain)


def table(records: list[dict[str, object]]) -> str:
    """Settings as rows, gammas as columns, the ratio in each cell."""
    return exact_ratios.ratio_grid(records, "gamma", float, lambda g: f"gamma = {g:g}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--settings", nargs="+", required=True)
    parser.add_argument("--gammas", nargs="+", type=float, required=True)
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    args = parser.parse_args()
    for gamma in args.gammas:
        if not 0.0 < gamma < 1.0:
            parser.error(f"--gammas takes numbers in (0, 1), got {gamma}")
    records = rows(args.settings, args.gammas)
    text = table(records)
    exact_ratios.write(args.out, "discount_horizon", records, HEADER, text)
    print(text)


if __name__ == "__main__":
    main()
