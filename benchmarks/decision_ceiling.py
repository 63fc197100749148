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
import csv
from pathlib import Path

from envs import solve, solve_decisions
from sb3_d3ql.experiments.presets import setting_config

FIELDS = ["setting", "segment", "ratio", "decision_gain", "exact_gain"]
HEADER = (
    "## The exact optimum of segment decisions over the per-slot optimum\n\n"
    "Each cell: `envs.solve_decisions(config, segment=d).gain` over `envs.solve(config).gain` "
    "(`benchmarks/decision_ceiling.py`; rows in `decision_ceiling.csv`).\n\n"
)


def rows(settings: list[str], segments: list[int]) -> list[dict[str, object]]:
    out = []
    for name in settings:
        config = setting_config(name)
        gain = float(solve(config).gain)
        for segment in segments:
            decision_gain = float(solve_decisions(config, segment=segment).gain)
            out.append(
                {
                    "setting": name,
                    "segment": segment,
                    "ratio": round(decision_gain / gain, 4),
                    "decision_gain": round(decision_gain, 4),
                    "exact_gain": round(gain, 4),
                }
            )
            print(f"{name} segment {segment}: {decision_gain / gain:.4f}", flush=True)
    return out


def table(records: list[dict[str, object]]) -> str:
    """Settings as rows, segments as columns, the ratio in each cell."""
    segments = sorted({int(r["segment"]) for r in records})
    settings = list(dict.fromkeys(str(r["setting"]) for r in records))
    cell = {(str(r["setting"]), int(r["segment"])): float(r["ratio"]) for r in records}
    lines = [
        "| setting | " + " | ".join(f"{d} m" for d in segments) + " |",
        "|---" * (len(segments) + 1) + "|",
    ]
    for name in settings:
        values = " | ".join(f"{cell[(name, d)]:.3f}" for d in segments)
        lines.append(f"| {name} | {values} |")
    return "\n".join(lines)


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
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "decision_ceiling.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(records)
    text = table(records)
    (args.out / "decision_ceiling.md").write_text(HEADER + text + "\n")
    print(text)


if __name__ == "__main__":
    main()
