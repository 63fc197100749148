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
import csv
from pathlib import Path

from envs import solve
from sb3_d3ql.experiments.presets import setting_config

FIELDS = ["setting", "gamma", "ratio", "policy_gain", "exact_gain"]
HEADER = (
    "## The exact gamma-discounted optimum over the average-reward optimum\n\n"
    'Each cell: `envs.solve(config, "discounted", gamma=gamma).policy_gain()` over '
    "`envs.solve(config).gain` (`benchmarks/discount_horizon.py`; rows in "
    "`discount_horizon.csv`).\n\n"
)


def rows(settings: list[str], gammas: list[float]) -> list[dict[str, object]]:
    out = []
    for name in settings:
        config = setting_config(name)
        gain = float(solve(config).gain)
        for gamma in gammas:
            policy_gain = float(solve(config, "discounted", gamma=gamma).policy_gain())
            out.append(
                {
                    "setting": name,
                    "gamma": gamma,
                    "ratio": round(policy_gain / gain, 4),
                    "policy_gain": round(policy_gain, 4),
                    "exact_gain": round(gain, 4),
                }
            )
            print(f"{name} gamma {gamma}: {policy_gain / gain:.4f}", flush=True)
    return out


def table(records: list[dict[str, object]]) -> str:
    """Settings as rows, gammas as columns, the ratio in each cell."""
    gammas = sorted({float(r["gamma"]) for r in records})
    settings = list(dict.fromkeys(str(r["setting"]) for r in records))
    cell = {(str(r["setting"]), float(r["gamma"])): float(r["ratio"]) for r in records}
    lines = [
        "| setting | " + " | ".join(f"gamma = {g:g}" for g in gammas) + " |",
        "|---" * (len(gammas) + 1) + "|",
    ]
    for name in settings:
        values = " | ".join(f"{cell[(name, g)]:.3f}" for g in gammas)
        lines.append(f"| {name} | {values} |")
    return "\n".join(lines)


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
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "discount_horizon.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(records)
    text = table(records)
    (args.out / "discount_horizon.md").write_text(HEADER + text + "\n")
    print(text)


if __name__ == "__main__":
    main()
