"""``sb3-d3ql transfer``: the paper's transfer-learning scenarios (Section V-C, Fig. 11).

Scenario 1 learns ``M_T1`` (trajectory changed), scenario 2 ``M_T2`` (arrival probabilities
changed). Each compares D3QL from scratch with D3QL-TL of every transfer scheme: ET with 50 and
1000 experiences, PT, and hybrid with 50 and 1000 experiences. The source is the D3QL run on
``M_S`` of the same seed (:func:`~sb3_d3ql.experiments.runners.transfer_source`: Fig. 6a's
D3QL run of that seed, which it reuses); experiences are those it gathered within 20 m of the
station. Every learner is a run of the reproduce grid (the shipped zoo entry through the one
runner), so reruns recompute nothing, and ``--n-jobs`` and ``--storage`` work as in
``sb3-d3ql reproduce``.

Outputs in ``--out``: ``transfer<k>.csv`` (one row per run), ``transfer<k>_curves.csv``,
``fig11_transfer<k>.png`` (mean and 95% band over seeds) and ``transfer<k>.md``: per scheme,
mean (min..max over seeds) of the initial greedy performance, its jump-start over D3QL, the
final performance (mean of the last :data:`WINDOW` curve points), its asymptotic gain over D3QL,
the training slots to reach 90% of the target's exact optimum, and the ratio to that optimum
at the paper's target budget (the last curve point at or before :data:`EARLY_SLOTS`); then
each scheme minus every other, paired by seed, for the final ratio, the initial performance,
the slots to 90% and the ratio at the paper's budget.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from envs import UAVConfig, solve
from sb3_d3ql.experiments import plots
from sb3_d3ql.experiments.grid import (
    KeptEntriesError,
    collect,
    default_storage,
    print_pending,
    run_grid,
    withheld_outputs,
)
from sb3_d3ql.experiments.options import (
    EXIT_CODES,
    add_n_jobs,
    check_config_dir,
    check_output,
    check_unique_seeds,
    seed_type,
)
from sb3_d3ql.experiments.presets import PRESETS, Preset, get_preset
from sb3_d3ql.experiments.runners import RunSpec
from sb3_d3ql.experiments.tables import FAIL_RATIO, runs_table, setting_table, write_text
from sb3_d3ql.zoo.tuning import StorageError

#: scenario -> target MDP.
SCENARIOS: dict[int, str] = {1: "M_T1", 2: "M_T2"}
#: The schemes of Fig. 11: (name, algorithm, experiences). "D3QL, first step" is the control:
#: D3QL from scratch that, like the transfer learners, learns from its first step.
SCHEMES: tuple[tuple[str, str, int], ...] = (
    ("D3QL", "d3ql", 0),
    ("D3QL, first step", "d3ql_from_start", 0),
    ("ET-50", "tl_experience", 50),
    ("ET-1000", "tl_experience", 1000),
    ("PT", "tl_policy", 0),
    ("hybrid-50", "tl_hybrid", 50),
    ("hybrid-1000", "tl_hybrid", 1000),
)
#: Curve points averaged for the final (asymptotic) performance.
WINDOW = 3
#: Time-to-threshold level, as a fraction of the target's exact optimal gain.
THRESHOLD = FAIL_RATIO
#: The paper's target budget (training slots): ``early_ratio`` is the last curve point at or
#: before it, over the target's exact optimum.
EARLY_SLOTS = PRESETS["paper"].transfer_train_steps
_EARLY = f"at <= {EARLY_SLOTS} slots / optimum"


def schemes(preset: Preset) -> list[tuple[str, str, int]]:
    """:data:`SCHEMES` with the experience counts scaled by ``preset.experience_scale`` (at
    least 1; the names keep the paper's counts)."""
    scale = preset.experience_scale
    return [(name, a, max(1, round(n * scale)) if n else 0) for name, a, n in SCHEMES]


def build_grid(
    scenario: int, preset: Preset, algorithms: Sequence[str] | None = None
) -> dict[str, list[RunSpec]]:
    """The runs of one scenario by scheme name: every scheme for every preset seed.

    :param algorithms: only the schemes of these algorithms (``d3ql``, ``d3ql_from_start``,
        ``tl_experience``, ``tl_policy``, ``tl_hybrid``; default: every scheme).
    """
    if scenario not in SCENARIOS:
        raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got {scenario!r}")
    hyperparameters = tuple(sorted(preset.hyperparameters.get("d3ql", {}).items()))
    return {
        name: [
            RunSpec(
                f"transfer{scenario}",
                algorithm,
                seed,
                budget=preset.transfer_train_steps,
                eval_slots=preset.eval_slots,
                curve_points=preset.transfer_curve_points,
                curve_eval_slots=preset.curve_eval_slots,
                hyperparameters=hyperparameters,
                source_budget=preset.train_steps if algorithm.startswith("tl_") else 0,
                scenario=SCENARIOS[scenario],
                n_experiences=n,
            )
            for seed in preset.seeds
        ]
        for name, algorithm, n in schemes(preset)
        if algorithms is None or algorithm in algorithms
    }


def _slots_to(curve: Sequence[Sequence[float]], level: float) -> float:
    """First training slots at which ``curve`` reaches ``level`` (``inf`` if never)."""
    for slots, value in curve:
        if value >= level:
            return float(slots)
    return math.inf


def scheme_metrics(records: Sequence[dict[str, Any]], optimum: float) -> pd.DataFrame:
    """One row per scheme and seed: ``initial``, ``final`` (average reward per slot),
    ``jump_start`` and ``asymptotic_gain`` (minus D3QL's of the same seed),
    ``slots_to_threshold`` (to :data:`THRESHOLD` x ``optimum``; ``inf``: never) and
    ``early_ratio`` (the last curve point at or before :data:`EARLY_SLOTS` training slots, over
    ``optimum``)."""
    rows = []
    for r in records:
        curve = r.get("curve") or []
        if not curve:
            continue
        values = np.array([v for _, v in curve])
        early = [v for slots, v in curve if slots <= EARLY_SLOTS]
        rows.append(
            {
                "scheme": r["scheme"],
                "seed": r["seed"],
                "initial": float(values[0]),
                "final": float(values[-WINDOW:].mean()),
                "final_ratio": float(values[-WINDOW:].mean()) / optimum,
                "slots_to_threshold": _slots_to(curve, THRESHOLD * optimum),
                "early_ratio": float(early[-1]) / optimum if early else math.nan,
            }
        )
    frame = pd.DataFrame(rows)
    if frame.empty:
        return frame
    base = frame[frame["scheme"] == "D3QL"].set_index("seed")
    frame["jump_start"] = frame["initial"] - frame["seed"].map(base["initial"])
    frame["asymptotic_gain"] = frame["final"] - frame["seed"].map(base["final"])
    return frame


def _cell(values: pd.Series, digits: int = 3) -> str:
    values = values.dropna().astype(float)
    if values.empty:
        return "n/a"
    if np.isinf(values).any():
        reached = values[np.isfinite(values)]
        return f"{len(reached)}/{len(values)} reach it" + (
            f", median {np.median(reached):.0f}" if len(reached) else ""
        )
    if digits == 0:
        return f"{values.mean():.0f} ({values.min():.0f}..{values.max():.0f})"
    return f"{values.mean():.{digits}f} ({values.min():.{digits}f}..{values.max():.{digits}f})"


def markdown(scenario: int, metrics: pd.DataFrame, optimum: float, notes: Sequence[str]) -> str:
    """The scenario's table: mean (min..max over seeds) of each metric per scheme."""
    lines = [f"# transfer scenario {scenario} (target {SCENARIOS[scenario]})\n"]
    lines += [f"- {note}\n" for note in notes]
    lines.append(
        f"- exact optimum of the target: {optimum:.4f} per slot; threshold "
        f"{THRESHOLD:g} x optimum = {THRESHOLD * optimum:.4f}; final = mean of the last "
        f"{WINDOW} curve points\n\n"
    )
    lines.append(
        "| scheme | seeds | initial | jump-start vs D3QL | final | final / optimum | "
        f"asymptotic gain vs D3QL | slots to threshold | {_EARLY} |\n"
        "|---|---|---|---|---|---|---|---|---|\n"
    )
    for name, _, _ in SCHEMES:
        g = metrics[metrics["scheme"] == name] if len(metrics) else metrics
        if g.empty:
            continue
        lines.append(
            f"| {name} | {len(g)} | {_cell(g['initial'])} | {_cell(g['jump_start'])} | "
            f"{_cell(g['final'])} | {_cell(g['final_ratio'])} | {_cell(g['asymptotic_gain'])} | "
            f"{_cell(g['slots_to_threshold'], 0)} | {_cell(g['early_ratio'])} |\n"
        )
    for title, column, digits in (
        ("final / optimum", "final_ratio", 3),
        ("initial", "initial", 3),
        ("slots to threshold", "slots_to_threshold", 0),
        (_EARLY, "early_ratio", 3),
    ):
        matrix = paired_matrix(metrics, column, digits)
        if matrix:
            lines.append(f"\n## {title}: each scheme minus another, seed by seed\n\n{matrix}")
    return "".join(lines)


def final_models_table(records: Sequence[dict[str, Any]], optimum: float) -> str:
    """Markdown (:func:`~sb3_d3ql.experiments.tables.setting_table`): per scheme, the ratio of
    its final models' average reward per slot (each scored over the records' ``eval_slots``
    slots) to the target's exact ``optimum``: median, min, seeds at 0.9 or above, the median
    training slots and seconds, and whether the median is at least 0.95 with every seed at
    least 0.9 (on ``M_T1`` 15-m decisions allow at most 0.945 of the optimum: never).

    :param records: the scenario's run records, each with its ``scheme``.
    """
    rows = [
        {"setting": r["setting"], "value": 0.0, "algorithm": r["scheme"], "seed": r["seed"],
         "average_reward": r["average_reward"], "training_slots": r.get("training_slots"),
         "train_seconds": r.get("train_seconds"), "exact_gain": None}
        for r in records
        if r.get("average_reward") is not None
    ]  # fmt: skip
    if not rows:
        return ""
    optimum_row = {**rows[0], "algorithm": "optimum", "exact_gain": optimum}
    frame = pd.DataFrame([optimum_row, *rows])
    return setting_table(frame, [name for name, _, _ in SCHEMES])


def paired_matrix(metrics: pd.DataFrame, column: str, digits: int = 3) -> str:
    """Markdown: ``column`` of the row's scheme minus the column's, paired by seed, as the mean
    difference with its 95% t-interval (:func:`~sb3_d3ql.experiments.verdicts.interval`), to
    ``digits`` decimals; a claim "row above column" holds when the interval is above 0 and does
    not reproduce when it is below (:func:`~sb3_d3ql.experiments.verdicts.verdict`).

    Empty with fewer than two schemes. Only finite values are paired: a seed that never
    reaches the threshold (``slots_to_threshold`` is ``inf``) is left out of that pair, and a
    cell paired over fewer seeds than the pair shares says how many (``n=3 of 5``).

    :param metrics: :func:`scheme_metrics` rows.
    """
    from sb3_d3ql.experiments.verdicts import interval, paired_differences, signed

    present = [name for name, _, _ in SCHEMES if name in set(metrics.get("scheme", ()))]
    if len(present) < 2:
        return ""
    values = {
        name: dict(zip(g["seed"].astype(int), g[column].astype(float), strict=True))
        for name, g in metrics.groupby("scheme")
    }
    finite = {
        name: {seed: v for seed, v in by_seed.items() if math.isfinite(v)}
        for name, by_seed in values.items()
    }
    lines = [
        "| row minus column | " + " | ".join(present) + " |",
        "|---|" + "---|" * len(present),
    ]
    for row in present:
        cells = []
        for other in present:
            shared = set(values[row]) & set(values[other])
            paired = set(finite[row]) & set(finite[other])
            if row == other or not paired:
                cells.append("")
                continue
            found = interval(paired_differences(finite[row], finite[other]))
            cell = signed(found, digits)
            if len(paired) < len(shared):
                cell += f" (n={len(paired)} of {len(shared)})"
            cells.append(cell)
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_scenario(
    scenario: int,
    preset: Preset,
    out: Path,
    storage: str | None = None,
    n_jobs: int = 1,
    progress: bool = True,
    report_only: bool = False,
    algorithms: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Run (or, with ``report_only``, only report) one scenario's grid and write its outputs.

    :param algorithms: only the schemes of these algorithms (:func:`build_grid`).
    :return: ``{"records": {key: record}, "pending": [keys], "files": [paths]}``.
    """
    out = Path(out)
    experiment = f"transfer{scenario}"
    grid = build_grid(scenario, preset, algorithms)
    names = {s.key: name for name, runs in grid.items() for s in runs}
    specs = [s for runs in grid.values() for s in runs]
    if report_only:
        records = collect(specs, out, storage or default_storage(out), experiment)
    else:
        records = run_grid(specs, out, experiment, storage, n_jobs, progress)
    ordered = [{**records[s.key], "scheme": names[s.key]} for s in specs if s.key in records]
    pending = [s.key for s in specs if s.key not in records]
    withheld = withheld_outputs(out, pending, report_only, experiment, len(specs))
    if withheld:
        return {"records": records, "pending": pending, "files": [], "withheld": withheld}
    optimum = solve(UAVConfig.scenario(SCENARIOS[scenario])).gain
    files = [out / f"{experiment}.csv", out / f"{experiment}_curves.csv"]
    write_text(files[0], runs_table(ordered).to_csv(index=False))
    curves = pd.DataFrame(
        [
            {"algorithm": r["scheme"], "seed": r["seed"], "point": point, "slots": slots,
             "average_reward": value, "key": r["key"]}
            for r in ordered
            for point, (slots, value) in enumerate(r.get("curve") or [])
        ],
        columns=["algorithm", "seed", "point", "slots", "average_reward", "key"],
    )  # fmt: skip
    write_text(files[1], curves.to_csv(index=False))
    if len(curves):
        references = pd.DataFrame([{"algorithm": "optimum", "average_reward": optimum}])
        title = f"Fig. 11: scenario {scenario}, target {SCENARIOS[scenario]}"
        files.append(
            plots.plot_convergence(curves, references, out / f"fig11_{experiment}.png", title=title)
        )
    # The source is named only when a transfer scheme runs; counts only of the schemes run.
    source = ""
    if any(s.algorithm.startswith("tl_") for s in specs):
        source = f"source D3QL on M_S for {preset.train_steps} slots, "
    notes = [
        f"preset `{preset.name}`: {source}target {preset.transfer_train_steps} slots, "
        f"{preset.transfer_curve_points} curve points of {preset.curve_eval_slots} slots, "
        f"seeds {list(preset.seeds)}"
    ]
    counts = ", ".join(f"{name} {n}" for name, _, n in schemes(preset) if n and name in grid)
    if preset.experience_scale != 1 and counts:
        notes.append(
            f"experience counts scaled by {preset.experience_scale} (the schemes keep the "
            f"paper's names): {counts}"
        )
    if pending:
        notes.append(f"{len(pending)} run(s) without a result yet")
    metrics = scheme_metrics(ordered, optimum)
    files.append(out / f"{experiment}.md")
    text = markdown(scenario, metrics, optimum, notes)
    final = final_models_table(ordered, optimum)
    if final:
        eval_slots = ordered[0].get("eval_slots")
        text += f"\n## The final models, each scored over {eval_slots} slots\n\n{final}"
    write_text(files[-1], text)
    return {"records": records, "pending": pending, "files": files}


def main(argv: list[str]) -> int:
    """Entry point of ``sb3-d3ql transfer``."""
    parser = argparse.ArgumentParser(
        prog="sb3-d3ql transfer",
        description="The paper's transfer-learning scenarios (Fig. 11). Reruns skip the runs "
        "already in the output.",
    )
    parser.add_argument("--scenario", type=int, nargs="+", choices=sorted(SCENARIOS),
                        default=sorted(SCENARIOS))  # fmt: skip
    parser.add_argument("--preset", default="quick", choices=sorted(PRESETS),
                        help="budgets and seeds (default: quick, small budgets)")  # fmt: skip
    parser.add_argument("--seeds", type=seed_type, nargs="+", help="seeds (default: the preset's)")
    parser.add_argument("--algorithms", nargs="+", choices=sorted({a for _, a, _ in SCHEMES}),
                        help="run only the schemes of these algorithms")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("results"),
                        help="output directory (default: results)")  # fmt: skip
    parser.add_argument("--storage", help="Optuna storage shared by the workers")
    add_n_jobs(parser, help="worker processes on this machine")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing; write the outputs from the results so far")  # fmt: skip
    parser.epilog = EXIT_CODES
    args = parser.parse_args(argv)
    check_unique_seeds(parser, args.seeds)
    check_config_dir(parser)
    preset = get_preset(args.preset)
    if args.seeds:
        try:
            preset = preset.replace(seeds=tuple(args.seeds))
        except ValueError as error:
            parser.error(str(error))
    check_output(parser, args.out, args.storage)
    incomplete = False
    for scenario in args.scenario:
        try:
            result = run_scenario(
                scenario, preset, args.out, args.storage, args.n_jobs, not args.no_progress,
                args.report_only, args.algorithms,
            )  # fmt: skip
        except (StorageError, KeptEntriesError) as error:
            parser.error(str(error))
        if result["pending"]:
            print_pending(f"transfer{scenario}", args.out, result)
            incomplete = True
        for path in result["files"]:
            print(f"[transfer{scenario}] wrote {path}")
    return 1 if incomplete else 0
