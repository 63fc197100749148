"""Sweep learners past their sweep budget: learning curves at chosen settings of a sweep.

The sweeps of ``sb3-d3ql reproduce`` (Figs. 7-10) train D3QL for 1.5e5 slots and D3QL-TL for
7.5e4 and score only the final model. This benchmark trains the same learners (the same zoo
entries, runner and resumable grid) at chosen settings for ``--budget`` slots with
``--curve-points`` greedy evaluations of ``--curve-eval-slots`` slots (slot 0 included), then
scores the final model over ``--eval-slots`` slots. A curve that still rises at the end says a
setting is short of budget; a flat one, that the learner is stuck on a plateau.

A D3QL budget above 1.5e5 slots needs more decisions than the entry's ``n_timesteps``: the
run then gets ``n_timesteps`` scaled by ``budget / 1.5e5`` and ``exploration_fraction`` divided
by it, so it explores for the same decisions as the entry (only PER's ``beta`` anneals more
slowly). D3QL-TL takes its experiences from the sweep's D3QL run of its setting and seed
(1.5e5 slots), as in ``reproduce``.

The runs share ``OUT/runs`` and ``OUT/models`` with ``sb3-d3ql reproduce`` (``--out
docs/results`` reuses the sweep's D3QL sources and exact optima); a rerun recomputes nothing.
Writes ``OUT/<sweep>_budget.csv`` (one row per run and curve point: ``sweep, value,
algorithm, seed, budget, point, slots, average_reward, ratio``; the final evaluation has
``slots = -1``; the rows of other runs, from earlier invocations, are kept) and prints, per
setting and learner, the median ratio to the exact optimum over the seeds at each curve point
(at the seeds' mean slots) and at the end.

Run: ``python benchmarks/sweep_budget.py --sweep t_b --values 40 50 --algorithms d3ql
--budget 300000 --seeds 10 11 --n-jobs 2 --out docs/results``.
"""

from __future__ import annotations

import argparse
import statistics
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_d3ql import zoo
from sb3_d3ql.experiments.grid import KeptEntriesError, run_grid
from sb3_d3ql.experiments.options import add_n_jobs
from sb3_d3ql.experiments.presets import SWEEP_AXES, get_preset
from sb3_d3ql.experiments.reproduce import SWEEP_LEARNERS, build_grid
from sb3_d3ql.experiments.runners import ZOO_ENV_ID, RunSpec
from sb3_d3ql.experiments.tables import save_csv

PAPER = get_preset("paper")
#: The sweep budget of D3QL (slots) and the D3QL-TL source's.
SWEEP_BUDGET = PAPER.sweep_steps


def overrides(algorithm: str, budget: int) -> tuple[tuple[str, Any], ...]:
    """Zoo overrides that let a D3QL run of ``budget`` slots explore as the entry does."""
    scale = budget / SWEEP_BUDGET
    if algorithm != "d3ql" or scale <= 1:
        return ()
    entry = zoo.entry("d3ql", ZOO_ENV_ID)
    return (
        ("exploration_fraction", round(float(entry["exploration_fraction"]) / scale, 6)),
        ("n_timesteps", round(float(entry["n_timesteps"]) * scale)),
    )


def build(args: argparse.Namespace) -> tuple[list[RunSpec], list[RunSpec]]:
    """The learner runs and the exact optima (the sweep's own runs) of the chosen settings."""
    values = {float(v) for v in args.values}
    optima = [s for s in build_grid(args.sweep, PAPER, ["optimum"]) if s.value in values]
    missing = values - {s.value for s in optima}
    if missing:
        accepted = [s.value for s in build_grid(args.sweep, PAPER, ["optimum"])]
        raise ValueError(f"--values {sorted(missing)} are not {args.sweep} settings: {accepted}")
    learners = []
    for value in args.values:
        for algorithm in args.algorithms:
            tl = algorithm == "d3ql_tl"
            for seed in args.seeds:
                spec = RunSpec(
                    args.sweep,
                    algorithm,
                    seed,
                    sweep=args.sweep,
                    value=float(value),
                    budget=args.budget,
                    eval_slots=args.eval_slots,
                    curve_points=args.curve_points,
                    curve_eval_slots=args.curve_eval_slots,
                    hyperparameters=overrides(algorithm, args.budget),
                    source_budget=SWEEP_BUDGET if tl else 0,
                )
                learners.append(spec)
    return learners, optima


def rows(
    learners: list[RunSpec], records: dict[str, dict[str, Any]], gains: dict[float, float]
) -> Iterator[dict[str, Any]]:
    """One row per run and curve point (the final evaluation at ``slots = -1``)."""
    for spec in learners:
        record = records.get(spec.key)
        if record is None:
            continue
        gain = gains[float(spec.value)]
        points = [*record["curve"], [-1, record["average_reward"]]]
        for point, (slots, reward) in enumerate(points):
            yield {
                "sweep": spec.sweep,
                "value": spec.value,
                "algorithm": spec.algorithm,
                "seed": spec.seed,
                "budget": spec.budget,
                "point": point,
                "slots": int(slots),
                "average_reward": float(reward),
                "ratio": float(reward) / gain,
            }


def merged_csv(path: Path, table: list[dict[str, Any]]) -> pd.DataFrame:
    """``table`` after the rows of ``path`` from other runs (other settings, learners, seeds or
    budgets: earlier invocations)."""
    frame = pd.DataFrame(table)
    if not path.is_file():
        return frame
    run = ["value", "algorithm", "seed", "budget"]
    earlier = pd.read_csv(path)
    kept = earlier[~earlier.set_index(run).index.isin(frame.set_index(run).index)]
    return pd.concat([kept, frame], ignore_index=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sweep", required=True, choices=SWEEP_AXES)
    parser.add_argument("--values", nargs="+", type=float, required=True)
    parser.add_argument("--algorithms", nargs="+", choices=SWEEP_LEARNERS, default=["d3ql"])
    parser.add_argument("--budget", type=int, default=300_000, help="training slots")
    parser.add_argument("--seeds", nargs="+", type=int, default=list(PAPER.sweep_seeds))
    parser.add_argument("--eval-slots", type=int, default=PAPER.eval_slots)
    parser.add_argument("--curve-points", type=int, default=7)
    parser.add_argument("--curve-eval-slots", type=int, default=PAPER.curve_eval_slots)
    add_n_jobs(parser, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/sweep_budget"))
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args()
    for name in ("budget", "curve_points", "curve_eval_slots", "eval_slots"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")

    try:
        learners, optima = build(args)
    except ValueError as error:
        parser.error(str(error))
    try:
        exact = run_grid(optima, args.out, args.sweep, n_jobs=1, progress=False)
        records = run_grid(
            learners, args.out, f"{args.sweep}_budget", n_jobs=args.n_jobs, progress=args.progress
        )
    except KeptEntriesError as error:
        parser.error(str(error))
    gains = {float(s.value): float(exact[s.key]["exact_gain"]) for s in optima}
    table = list(rows(learners, records, gains))
    if not table:
        raise SystemExit("no learner run has a result yet")
    path = args.out / f"{args.sweep}_budget.csv"
    save_csv(merged_csv(path, table), path)
    print(f"wrote {path}")
    for value in args.values:
        for algorithm in args.algorithms:
            mine = [r for r in table if r["value"] == value and r["algorithm"] == algorithm]
            cells = []
            for point in sorted({r["point"] for r in mine}):
                at = [r for r in mine if r["point"] == point]
                ratio = statistics.median(r["ratio"] for r in at)
                slots = statistics.mean(r["slots"] for r in at)
                cells.append(f"{'end' if slots < 0 else f'{slots:.0f}'}: {ratio:.3f}")
            print(f"{args.sweep}={value:g} {algorithm}: " + ", ".join(cells))


if __name__ == "__main__":
    main()
