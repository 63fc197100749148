"""One learner of a sweep in two sets of committed runs, paired by seed and setting.

Each set is a ``reproduce`` output folder of the preset ``full`` (its ``<sweep>.csv``, one row
per run). The learner's rows of ``--learner-set`` are paired, seed by seed, with its rows of
``--baseline-set`` at each setting (ratios to the exact optimum of the ``optimum`` rows):
the paired difference with its 95% interval and the verdict of the claim "better", as in the
summaries' "D3QL-TL against D3QL" tables (``tables.sweep_paired_table``), then the runs
without a chosen return (0 voluntary returns in the 50 000-slot evaluation) in each set.

For example the shipped D3QL entry (``full_zone_ends``) against the same entry without zone
ends (``full_snapshot``): ``python benchmarks/paired_sets.py --sweep p3 --learner-set
docs/results/full_zone_ends --baseline-set docs/results/full_snapshot``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from sb3_d3ql.experiments.tables import sweep_paired_table


def paired(sweep: str, learner_set: Path, baseline_set: Path, algorithm: str = "d3ql") -> str:
    """The Markdown of the module docstring for ``algorithm`` of ``sweep``."""
    mine = pd.read_csv(learner_set / f"{sweep}.csv")
    base = pd.read_csv(baseline_set / f"{sweep}.csv")
    names = (f"{algorithm} ({learner_set.name})", f"{algorithm} ({baseline_set.name})")
    runs = pd.concat(
        [
            mine[mine["algorithm"] == algorithm].assign(algorithm=names[0]),
            base[base["algorithm"] == algorithm].assign(algorithm=names[1]),
            base[base["algorithm"] == "optimum"],
        ]
    )
    table = sweep_paired_table(runs, *names)
    if not table:
        raise ValueError(f"{sweep}: no {algorithm} runs of both sets at a setting with an optimum")
    learned = [frame[frame["algorithm"] == algorithm] for frame in (mine, base)]
    keys = [set(zip(rows["setting"], rows["seed"], strict=True)) for rows in learned]
    shared = keys[0] & keys[1]
    lines = [table, "| set | paired runs | without a chosen return |", "|---|---|---|"]
    for name, rows in zip(names, learned, strict=True):
        rows = rows[[(s, d) in shared for s, d in zip(rows["setting"], rows["seed"], strict=True)]]
        lines.append(f"| {name} | {len(rows)} | {int((rows['voluntary_returns'] == 0).sum())} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sweep", required=True, choices=("t_b", "v_r", "p3", "E"))
    parser.add_argument("--learner-set", type=Path, required=True)
    parser.add_argument("--baseline-set", type=Path, required=True)
    parser.add_argument("--algorithm", default="d3ql")
    args = parser.parse_args()
    print(paired(args.sweep, args.learner_set, args.baseline_set, args.algorithm), end="")


if __name__ == "__main__":
    main()
