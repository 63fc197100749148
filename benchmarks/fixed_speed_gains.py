"""The exact average reward per slot of the fixed-speed policies at every sweep setting.

A fixed-speed policy is deterministic and the dynamics are deterministic given the action (only
the packets are random), so its average reward from ``(0, E)`` (eq. 5) is exact:
``FixedSpeedPolicy.exact_gain``, ``envs.solver.policy_gain`` of the action table that flies at
one speed everywhere (a depleted UAV is sent back whatever the action). The sweeps' 50 000-slot
runs of these policies are one sample each; these are the values they sample, beside the exact
optimum's gain. One row per
(setting, policy) in ``--out``/fixed_speed_gains.csv (reward per slot and ratio to the optimum,
4 digits) and a Markdown table in fixed_speed_gains.md.

Run: ``python benchmarks/fixed_speed_gains.py --sweeps t_b v_r p3 E --out docs/results``
(exact solves, one core, a few minutes).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from envs import UAVConfig, fixed_speed_policies, solve
from sb3_d3ql.experiments import exact_ratios
from sb3_d3ql.experiments.presets import PAPER_SWEEPS, setting_config

HEADER = (
    "## The exact average reward per slot of the fixed speeds\n\n"
    "Each cell: the policy's exact average reward per slot from `s = 0, e = E` "
    "(`envs.solver.policy_gain`), and in brackets its ratio to the exact optimum "
    "(`benchmarks/fixed_speed_gains.py`; rows in `fixed_speed_gains.csv`).\n\n"
)

POLICIES = ("lowest", "middle", "highest")


def rows(sweeps: list[str]) -> list[dict[str, object]]:
    """One row per (sweep setting, fixed speed): ``setting``, ``policy``, ``ratio``,
    ``policy_gain`` and the optimum's ``exact_gain`` (reward per slot, 4 digits)."""
    out: list[dict[str, object]] = []
    for sweep in sweeps:
        for value in PAPER_SWEEPS[sweep]:
            setting = f"{sweep}={value:g}"
            optimum = solve(setting_config(setting))
            config: UAVConfig = optimum.table.config
            for name, policy in fixed_speed_policies(config).items():
                gain = policy.exact_gain(optimum.table)
                out.append(
                    {
                        "setting": setting,
                        "policy": name,
                        "ratio": round(gain / optimum.gain, 4),
                        "policy_gain": round(gain, 4),
                        "exact_gain": round(float(optimum.gain), 4),
                    }
                )
            print(f"{setting}: optimum {optimum.gain:.4f}", flush=True)
    return out


def table(records: list[dict[str, object]]) -> str:
    """One row per setting: the optimum's gain, then each fixed speed's gain (ratio)."""
    settings = list(dict.fromkeys(str(r["setting"]) for r in records))
    cell = {(str(r["setting"]), str(r["policy"])): r for r in records}
    lines = [
        "| setting | exact optimum | " + " | ".join(f"{p} speed" for p in POLICIES) + " |",
        "|---|---|" + "---|" * len(POLICIES),
    ]
    for name in settings:
        first = cell[(name, POLICIES[0])]
        cells = [
            f"{float(cell[(name, p)]['policy_gain']):.4f} ({float(cell[(name, p)]['ratio']):.3f})"
            for p in POLICIES
        ]
        lines.append(f"| {name} | {float(first['exact_gain']):.4f} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sweeps", nargs="+", choices=sorted(PAPER_SWEEPS), required=True)
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    args = parser.parse_args()
    records = rows(args.sweeps)
    text = table(records)
    exact_ratios.write(args.out, "fixed_speed_gains", records, HEADER, text)
    print(text)


if __name__ == "__main__":
    main()
