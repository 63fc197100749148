"""How much the decision view costs each UAV setting: the exact optimum of speeds held for a
segment, over the per-slot optimum.

A learner on ``envs.wrappers.DecisionWrapper(segment=d)`` chooses a speed only every ``d``
metres; it can do no better than that semi-MDP's optimum. For each setting (a scenario, or
``M_S`` with one sweep parameter changed) and each segment, ``envs.solve_decisions(config,
segment=d).gain`` over ``envs.solve(config).gain``. One row per (setting, segment) in
``--out``/decision_ceiling.csv and a Markdown table in decision_ceiling.md.

Run: ``python benchmarks/decision_ceiling.py --settings M_S M_T1 M_T2 t_b=30 t_b=40 p3=0.1
p3=0.25 v_r=3 v_r=4 E=200 E=550 E=800 --segments 5 10 15 20 --out docs/results`` (exact
solves, one core, about 15 minutes for these 12 settings).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from envs import UAVConfig, solve_decisions
from sb3_d3ql.experiments import exact_ratios

HEADER = (
    "## The exact optimum of segment decisions over the per-slot optimum\n\n"
    "Each cell: `envs.solve_decisions(config, segment=d).gain` over `envs.solve(config).gain` "
    "(`benchmarks/decision_ceiling.py`; rows in `decision_ceiling.csv`).\n\n"
)


def decision_gain(config: UAVConfig, segment: int) -> float:
    """Reward per slot of the exact optimum of ``segment``-metre decisions."""
    return float(solve_decisions(config, segment=segment).gain)


def rows(settings: list[str], segments: list[int]) -> list[dict[str, object]]:
    return exact_ratios.ratio_rows(settings, segments, "segment", "decision_gain", decision_gain)


def table(records: list[dict[str, object]]) -> str:
    """Settings as rows, segments as columns, the ratio in each cell."""
    return exact_ratios.ratio_grid(records, "segment", int, lambda d: f"{d} m")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--settings", nargs="+", required=True)
    parser.add_argument("--segments", nargs="+", type=int, required=True)
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    args = parser.parse_args()
    for segment in args.segments:
        if segment < 1:
            parser.error(f"--segments takes integers >= 1 (metres), got {segment}")
    records = rows(args.settings, args.segments)
    text = table(records)
    exact_ratios.write(args.out, "decision_ceiling", records, HEADER, text)
    print(text)


if __name__ == "__main__":
    main()
