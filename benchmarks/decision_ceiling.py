"""How much the decision view costs each UAV setting: the exact optimum of speeds held for a
segment, over the per-slot optimum.

A learner on ``envs.wrappers.DecisionWrapper(segment=d)`` chooses a speed only every ``d``
metres; it can do no better than that semi-MDP's optimum. For each setting (a scenario, or
``M_S`` with one sweep parameter changed) and each segment, ``envs.solve_decisions(config,
segment=d).gain`` over ``envs.solve(config).gain``. One row per (setting, segment) in
``--out``/decision_ceiling.csv and a Markdown table in decision_ceiling.md; with
``--zone-ends``, decisions that also end at the end of their zone
(``solve_decisions(config, segment=d, zone_ends=True)``), in decision_ceiling_zone_ends.csv/.md.

Run: ``python benchmarks/decision_ceiling.py --settings M_S M_T1 M_T2 t_b=30 t_b=40 p3=0.1
p3=0.25 v_r=3 v_r=4 E=200 E=550 E=800 --segments 5 10 15 20 --out docs/results`` (exact
solves, one core, about 5 minutes for these 12 settings); the same with ``--segments 5 10 15
20 --zone-ends``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from envs import UAVConfig, solve_decisions
from sb3_d3ql.experiments import exact_ratios


def header(zone_ends: bool) -> str:
    """The Markdown file's title and the call behind each cell."""
    title = "segment decisions that also end at zone ends" if zone_ends else "segment decisions"
    call = ", zone_ends=True" if zone_ends else ""
    return (
        f"## The exact optimum of {title} over the per-slot optimum\n\n"
        f"Each cell: `envs.solve_decisions(config, segment=d{call}).gain` over "
        f"`envs.solve(config).gain` (`benchmarks/decision_ceiling.py`; rows in "
        f"`{stem(zone_ends)}.csv`).\n\n"
    )


def stem(zone_ends: bool) -> str:
    """The output files' name."""
    return "decision_ceiling_zone_ends" if zone_ends else "decision_ceiling"


def decision_gain(config: UAVConfig, segment: int, zone_ends: bool = False) -> float:
    """Reward per slot of the exact optimum of ``segment``-metre decisions."""
    return float(solve_decisions(config, segment=segment, zone_ends=zone_ends).gain)


def rows(
    settings: list[str], segments: list[int], zone_ends: bool = False
) -> list[dict[str, object]]:
    return exact_ratios.ratio_rows(
        settings,
        segments,
        "segment",
        "decision_gain",
        lambda config, segment: decision_gain(config, segment, zone_ends),
    )


def table(records: list[dict[str, object]]) -> str:
    """Settings as rows, segments as columns, the ratio in each cell."""
    return exact_ratios.ratio_grid(records, "segment", int, lambda d: f"{d} m")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--settings", nargs="+", required=True)
    parser.add_argument("--segments", nargs="+", type=int, required=True)
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    parser.add_argument(
        "--zone-ends", action="store_true", help="decisions also end at the end of their zone"
    )
    args = parser.parse_args()
    for segment in args.segments:
        if segment < 1:
            parser.error(f"--segments takes integers >= 1 (metres), got {segment}")
    records = rows(args.settings, args.segments, args.zone_ends)
    text = table(records)
    exact_ratios.write(args.out, stem(args.zone_ends), records, header(args.zone_ends), text)
    print(text)


if __name__ == "__main__":
    main()
