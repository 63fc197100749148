"""Exact optima of ``M_S`` under the other readings of the paper's model.

The paper leaves some of the model open (``docs/model.md``, "gaps in the paper"). This script
solves ``M_S`` exactly (``envs.solve``, average reward per slot, eq. 5) under each reading this
package can express, so that a verdict on a reported reward (the paper's D3QL-TL at about 0.78
reward per slot) rests on every one of them, not only on the shipped reading:

- ``shipped``: ``UAVConfig.source()``;
- ``positional``: Table I's ``c1..c5`` taken in the order of eq. 4's ``c, w3, w4, w5, w6``
  (``w4 = 0.5``, ``w5 = 0.022``);
- ``no floor``: eq. 4 without the clip at ``r_b_floor`` (``r_b_floor=None``);
- ``positional, no floor``: both.

Several packets per slot is not expressible here (at most one packet per slot).

Writes ``OUT/readings.csv`` and ``OUT/readings.md``. Run:
``python benchmarks/readings.py --out docs/results``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from envs import UAVConfig, evaluate, fixed_speed_policies, solve
from sb3_d3ql.experiments.tables import save_csv, write_text

#: reading -> config overrides of M_S.
READINGS: dict[str, dict[str, object]] = {
    "shipped": {},
    "positional": {"w4": 0.5, "w5": 0.022},
    "no floor": {"r_b_floor": None},
    "positional, no floor": {"w4": 0.5, "w5": 0.022, "r_b_floor": None},
}
#: The paper's reported average reward per slot of D3QL-TL on M_S (Fig. 6a).
PAPER_D3QL_TL = 0.78


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/readings"))
    parser.add_argument("--eval-slots", type=int, default=50_000)
    args = parser.parse_args()
    rows = []
    for name, overrides in READINGS.items():
        config = UAVConfig.source(**overrides)
        result = solve(config)
        lowest = evaluate(fixed_speed_policies(config)["lowest"], config, args.eval_slots, seed=0)
        rows.append(
            {
                "reading": name,
                "overrides": ", ".join(f"{k}={v}" for k, v in overrides.items()) or "-",
                "exact_gain": result.gain,
                "lowest_speed": lowest.average_reward,
                "paper_d3ql_tl_possible": result.gain >= PAPER_D3QL_TL,
            }
        )
    frame = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    save_csv(frame, args.out / "readings.csv")
    lines = [
        "# Exact optima of M_S under the readings of the model\n",
        f"`python benchmarks/readings.py --out {args.out}`; the lowest speed scored over "
        f"{args.eval_slots} slots (seed 0).\n",
        "| reading | overrides of M_S | exact optimum (reward/slot) | lowest speed | "
        f"paper's {PAPER_D3QL_TL} possible |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['reading']} | {row['overrides']} | {row['exact_gain']:.4f} | "
            f"{row['lowest_speed']:.4f} | {'yes' if row['paper_d3ql_tl_possible'] else 'no'} |"
        )
    lines += [
        "",
        "Several packets per slot is a reading this model does not express (at most one packet "
        "per slot, `docs/model.md`).",
    ]
    write_text(args.out / "readings.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
