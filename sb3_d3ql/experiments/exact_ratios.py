"""Exact ceilings of a restricted learner: a restricted exact optimum over the per-slot one.

A learner limited in some way (a discount factor, decisions held over a segment) can do no
better than the exact optimum under that limit. :func:`ratio_rows` solves it for each setting
and each value of the limit and divides by ``envs.solve(config).gain``; :func:`ratio_grid` is
the Markdown table (settings as rows, values as columns); :func:`write` saves both. Used by
``benchmarks/discount_horizon.py`` and ``benchmarks/decision_ceiling.py``.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from envs import UAVConfig, solve
from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.experiments.presets import setting_config


def ratio_rows(
    settings: Sequence[str],
    values: Sequence[Any],
    column: str,
    gain_column: str,
    restricted_gain: Callable[[UAVConfig, Any], float],
) -> list[dict[str, object]]:
    """One row per (setting, value): ``setting``, ``column`` (the value), ``ratio``,
    ``gain_column`` (the restricted optimum's reward per slot) and ``exact_gain`` (per slot),
    rounded to 4 digits.

    :param settings: names :func:`~sb3_d3ql.experiments.presets.setting_config` accepts.
    :param restricted_gain: ``(config, value) -> reward per slot`` of the restricted optimum.
    """
    out: list[dict[str, object]] = []
    for name in settings:
        config = setting_config(name)
        gain = float(solve(config).gain)
        for value in values:
            restricted = float(restricted_gain(config, value))
            out.append(
                {
                    "setting": name,
                    column: value,
                    "ratio": round(restricted / gain, 4),
                    gain_column: round(restricted, 4),
                    "exact_gain": round(gain, 4),
                }
            )
            print(f"{name} {column} {value}: {restricted / gain:.4f}", flush=True)
    return out


def ratio_grid(
    records: Sequence[dict[str, object]],
    column: str,
    cast: Callable[[Any], Any],
    label: Callable[[Any], str],
) -> str:
    """Settings as rows (in order of appearance), the sorted values of ``column`` as columns
    (headed ``label(value)``), the ratio to 3 digits in each cell; ``cast`` reads a value (the
    CSV holds strings)."""
    values = sorted({cast(r[column]) for r in records})
    settings = list(dict.fromkeys(str(r["setting"]) for r in records))
    cell = {(str(r["setting"]), cast(r[column])): float(r["ratio"]) for r in records}
    lines = [
        "| setting | " + " | ".join(label(v) for v in values) + " |",
        "|---" * (len(values) + 1) + "|",
    ]
    for name in settings:
        lines.append(f"| {name} | " + " | ".join(f"{cell[(name, v)]:.3f}" for v in values) + " |")
    return "\n".join(lines)


def write(
    out: Path, stem: str, records: Sequence[dict[str, object]], header: str, table: str
) -> None:
    """Write ``out/<stem>.csv`` (the rows) and ``out/<stem>.md`` (``header`` + ``table``)."""
    out.mkdir(parents=True, exist_ok=True)
    rows = io.StringIO(newline="")
    writer = csv.DictWriter(rows, fieldnames=list(records[0]))
    writer.writeheader()
    writer.writerows(records)
    atomic_write_text(out / f"{stem}.csv", rows.getvalue())
    atomic_write_text(out / f"{stem}.md", header + table + "\n")
