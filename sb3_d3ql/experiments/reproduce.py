"""``sb3-d3ql reproduce NAME``: the paper's evaluation (Section V), figure by figure.

Experiments (each writes ``OUT/<name>.csv`` with one row per run, the PNG of its paper
figure and ``OUT/<name>.md``, a summary table):

- ``model`` (Figs. 4 and 5): the battery replacement reward over energy and distance, and the
  layouts of ``M_S``, ``M_T1`` and ``M_T2`` (no runs);
- ``convergence`` (Fig. 6a): average reward vs training steps of the learners on ``M_S``,
  with the exact optimum and the best fixed speed as reference lines
  (also ``convergence_curves.csv``);
- ``ablation``: D3QL and its ablations on ``M_S`` (``runners.ABLATIONS``: DQN, double-Q only,
  dueling only, uniform replay, no exploring starts, learning from the first step, the paper's
  settings), each under the entry's conditions, with learning curves (``fig6a_ablation.png``)
  and each one's paired per-seed difference to D3QL with its 95% interval and verdict;
- ``policy`` (Fig. 6b): energy vs time slot of the trained D3QL-TL next to the exact optimum,
  and a frame strip of each over its first battery cycle (``fig6b_cycle.png``)
  (also ``policy_trace.csv``);
- ``t_b``, ``v_r``, ``p3``, ``E`` (Figs. 7-10): the sweeps, for the fixed speeds, the learners
  and the exact optimum;
- ``discount``: the exact gamma-discounted optimum scored by average reward, against the
  average-reward optimum and the lowest speed (why gamma = 0.9 cannot reach the optimum);
- ``transfer`` (Fig. 11): both scenarios of ``sb3-d3ql transfer``
  (:mod:`sb3_d3ql.experiments.transfer`);
- ``all``: every one of them.

Runs are the points of an Optuna grid (:mod:`sb3_d3ql.experiments.grid`): reruns skip the
runs that have a result, ``--n-jobs`` spreads them over local processes and ``--storage``
shares one grid between machines.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from envs import UAVConfig
from sb3_d3ql.experiments import plots, transfer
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
    int_in_range,
    seed_type,
)
from sb3_d3ql.experiments.presets import (
    PAPER_GAMMA,
    PRESETS,
    SWEEP_AXES,
    Preset,
    get_preset,
)
from sb3_d3ql.experiments.runners import (
    ABLATIONS,
    FIXED_SPEEDS,
    LEARNERS,
    RunSpec,
    algorithm_names,
    get_algorithm,
    zoo_learners,
)
from sb3_d3ql.experiments.tables import (
    curve_paired_table,
    curve_to_end_table,
    paired_table,
    policy_table,
    ratio_table,
    run_table,
    runs_table,
    save_csv,
    setting_table,
    summary_table,
    sweep_paired_table,
    trend_table,
    write_text,
)
from sb3_d3ql.zoo.tuning import StorageError

#: Discount factors of the ``discount`` experiment, the paper's first.
DISCOUNTS = (PAPER_GAMMA, 0.95, 0.99, 0.995, 0.999)
#: Learners of the sweeps (Figs. 7-10), as in the paper's figures.
SWEEP_LEARNERS = ("d3ql", "d3ql_tl")
#: Fig. 11's transfer schemes that a sweep runs when ``--algorithms`` names them, each as the
#: scheme of :data:`.transfer.SCHEMES` named here (its experiences): at each setting a target
#: learner of ``transfer_train_steps`` slots from the ``M_S`` model of Fig. 6a of the same seed.
SWEEP_TRANSFERS = {"tl_experience": "ET-50", "tl_policy": "PT", "tl_hybrid": "hybrid-50"}
#: Exact references of the convergence plot and the sweeps.
OPTIMA = ("optimum", "optimum_nora")
#: Policies of a figure that are references, not learners.
REFERENCES = (*FIXED_SPEEDS, *OPTIMA, "optimum_discounted")
#: Training slots at which Fig. 6a's claims compare the curves: the first evaluation (the
#: paper's "after 4 000 iterations"), the plateau, about 7.5e4 (where the paper's D3QL-TL has
#: converged) and the budget.
CURVE_CLAIM_SLOTS = (10_000, 40_000, 80_000, 150_000)
EXPERIMENTS = ("model", "convergence", "ablation", "policy", *SWEEP_AXES, "discount", "transfer")


# ---------------------------------------------------------------------- grids
def _hp(preset: Preset, algorithm: str) -> tuple[tuple[str, Any], ...]:
    family = get_algorithm(algorithm).zoo_algo or algorithm
    return tuple(sorted(preset.hyperparameters.get(family, {}).items()))


def _convergence_run(
    preset: Preset, algorithm: str, seed: int, experiment: str = "convergence"
) -> RunSpec:
    """A learner run of Fig. 6a, with its learning curve and the energy trace of Fig. 6b."""
    return RunSpec(experiment, algorithm, seed, budget=preset.train_steps,
                   eval_slots=preset.eval_slots, curve_points=preset.curve_points,
                   curve_eval_slots=preset.curve_eval_slots, trace_slots=preset.policy_slots,
                   hyperparameters=_hp(preset, algorithm))  # fmt: skip


def build_grid(
    experiment: str, preset: Preset, algorithms: Sequence[str] | None = None
) -> list[RunSpec]:
    """The runs of one experiment (none for ``transfer``, whose runs :func:`_specs` and
    :func:`.transfer.build_grid` give).

    :param algorithms: restrict to these algorithm names (default: the experiment's own);
        ``ValueError`` naming the accepted ones for a name :func:`get_algorithm` does not know.
        A zoo learner named here (:func:`~sb3_d3ql.experiments.runners.zoo_learners`, e.g. a
        newly added algorithm) runs as a learner of ``convergence`` and of the sweeps; a
        transfer scheme (:data:`SWEEP_TRANSFERS`) as a learner of the sweeps, from ``M_S``.
    """
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; accepted: {[*EXPERIMENTS, 'all']}")
    if experiment == "model":
        return []  # figures of the model itself, no runs
    for name in algorithms or ():
        get_algorithm(name)

    def keep(names: Sequence[str]) -> list[str]:
        return [n for n in names if algorithms is None or n in algorithms]

    added = [n for n in algorithms or () if n in zoo_learners()]
    transfers = [n for n in algorithms or () if n in SWEEP_TRANSFERS]

    first = preset.seeds[0]
    specs: list[RunSpec] = []
    if experiment == "convergence":
        for name in keep([*FIXED_SPEEDS, *OPTIMA]):
            specs.append(RunSpec(experiment, name, first, eval_slots=preset.eval_slots))
        for name in preset.convergence_controls:
            get_algorithm(name)
        for name in keep(list(dict.fromkeys([*LEARNERS, *preset.convergence_controls, *added]))):
            specs += [_convergence_run(preset, name, seed) for seed in preset.seeds]
    elif experiment == "ablation":
        for name in keep(OPTIMA):
            specs.append(RunSpec(experiment, name, first, eval_slots=preset.eval_slots))
        for name in keep(["d3ql", *ABLATIONS]):
            specs += [_convergence_run(preset, name, seed, experiment) for seed in preset.seeds]
    elif experiment == "policy":
        # The trained D3QL-TL is the convergence run of the first seed (shared, not rerun).
        if algorithms is None or "d3ql_tl" in algorithms:
            specs.append(_convergence_run(preset, "d3ql_tl", first))
        if algorithms is None or "optimum" in algorithms:
            specs.append(RunSpec(experiment, "optimum", first, eval_slots=preset.eval_slots,
                                 trace_slots=preset.reference_trace_slots))  # fmt: skip
    elif experiment == "discount":
        for name in keep(["lowest", "optimum"]):
            specs.append(RunSpec(experiment, name, first, eval_slots=preset.eval_slots))
        if algorithms is None or "optimum_discounted" in algorithms:
            for gamma in DISCOUNTS:
                specs.append(RunSpec(experiment, "optimum_discounted", first, value=gamma,
                                     eval_slots=preset.eval_slots))  # fmt: skip
    elif experiment in SWEEP_AXES:
        for value in preset.sweeps.get(experiment, ()):
            for name in keep([*FIXED_SPEEDS, *OPTIMA]):
                specs.append(RunSpec(experiment, name, first, sweep=experiment,
                                     value=float(value), eval_slots=preset.eval_slots))  # fmt: skip
            for name in keep([*SWEEP_LEARNERS, *added]):
                tl = name == "d3ql_tl"
                budgets = {
                    "budget": preset.sweep_tl_steps if tl else preset.sweep_steps,
                    "source_budget": preset.sweep_steps if tl else 0,
                }
                for seed in preset.sweep_seed_list:
                    specs.append(RunSpec(experiment, name, seed, sweep=experiment,
                                         value=float(value), eval_slots=preset.eval_slots,
                                         hyperparameters=_hp(preset, name), **budgets))  # fmt: skip
            experiences = {scheme: n for scheme, _, n in transfer.schemes(preset)}
            for name in transfers:
                for seed in preset.sweep_seed_list:
                    specs.append(RunSpec(
                        experiment, name, seed, sweep=experiment, value=float(value),
                        budget=preset.transfer_train_steps, eval_slots=preset.eval_slots,
                        hyperparameters=_hp(preset, name), source_budget=preset.train_steps,
                        n_experiences=experiences[SWEEP_TRANSFERS[name]],
                    ))  # fmt: skip
    return specs


# ---------------------------------------------------------------------- outputs
def write_outputs(
    experiment: str, records: Sequence[dict[str, Any]], out: Path, notes: Sequence[str] = ()
) -> list[Path]:
    """Write the CSV, PNG and Markdown of one experiment from its records."""
    out = Path(out)
    runs = runs_table(records)
    written = [out / f"{experiment}.csv"]
    save_csv(runs, written[0])
    extra = ""
    if experiment in ("convergence", "ablation"):
        curves = pd.DataFrame(
            [{"algorithm": r["algorithm"], "seed": r["seed"], "point": point, "slots": slots,
              "average_reward": reward, "key": r["key"]}
             for r in records for point, (slots, reward) in enumerate(r.get("curve") or [])],
            columns=["algorithm", "seed", "point", "slots", "average_reward", "key"],
        )  # fmt: skip
        save_csv(curves, out / f"{experiment}_curves.csv")
        written.append(out / f"{experiment}_curves.csv")
        figure = "fig6a_convergence.png" if experiment == "convergence" else "fig6a_ablation.png"
        if len(curves) or len(runs):
            written.append(plots.plot_convergence(curves, runs, out / figure))
        if experiment == "ablation" and len(runs):
            extra = "\n## Against D3QL, seed by seed\n\n" + paired_table(runs, "d3ql", ABLATIONS)
        elif len(runs) and "d3ql_tl" in set(runs["algorithm"]):
            learners = [a for a in dict.fromkeys(runs["algorithm"]) if a not in REFERENCES]
            extra = "\n## Against D3QL-TL, seed by seed\n\n" + paired_table(
                runs, "d3ql_tl", learners
            )
            if "d3ql" in learners:
                extra += "\n## Against D3QL, seed by seed\n\n" + paired_table(
                    runs, "d3ql", learners
                )
            gains = runs[runs["algorithm"] == "optimum"]["exact_gain"].dropna()
            along = curve_paired_table(
                curves, float(gains.iloc[0]), "d3ql_tl", learners, CURVE_CLAIM_SLOTS
            ) if len(gains) and len(curves) else ""  # fmt: skip
            if along:
                extra += "\n## Against D3QL-TL along the curves, seed by seed\n\n" + along
                to_end = curve_to_end_table(
                    curves, float(gains.iloc[0]), "d3ql_tl", CURVE_CLAIM_SLOTS
                )
                if to_end:
                    extra += "\n## D3QL-TL along its curve against its last evaluation\n\n"
                    extra += to_end
    elif experiment == "policy":
        trace = pd.DataFrame(
            [{"algorithm": r["algorithm"], **row} for r in records for row in r.get("trace") or []]
        )
        save_csv(trace, out / "policy_trace.csv")
        written.append(out / "policy_trace.csv")
        if len(trace):
            written.append(plots.plot_policy(trace, out / "fig6b_policy.png"))
            strip = out / "fig6b_cycle.png"
            written.append(plots.plot_cycle_strip(trace, UAVConfig.source(), strip))
            extra = "\n" + policy_table(trace)
    elif experiment in SWEEP_AXES and len(runs):
        figure = SWEEP_AXES[experiment][0].replace(". ", "").lower()
        written.append(plots.plot_sweep(runs, experiment, out / f"{figure}_{experiment}.png"))
        # The sweep's learners, then any other (a zoo learner named in --algorithms).
        learners = [*SWEEP_LEARNERS] + [
            a
            for a in dict.fromkeys(runs["algorithm"])
            if a not in REFERENCES and a not in SWEEP_LEARNERS
        ]
        extra = "\n## Ratio to the exact optimum\n\n" + ratio_table(runs, learners)
        policies = [*FIXED_SPEEDS, *OPTIMA, *learners]
        trend = trend_table(runs, policies)
        if trend:
            extra += "\n## From the first setting to the last, seed by seed\n\n" + trend
            extra += "\n## Throughput from the first setting to the last, seed by seed\n\n"
            extra += trend_table(runs, policies, metric="throughput")
        per_setting = setting_table(runs, learners)
        if per_setting:
            extra += "\n## Per setting: seeds, slots and training time\n\n" + per_setting
        paired = sweep_paired_table(runs, "d3ql_tl", "d3ql")
        if paired:
            extra += "\n## D3QL-TL against D3QL, seed by seed\n\n" + paired
        every_run = run_table(runs, learners)
        if every_run:
            extra += "\n## Every learner run\n\n" + every_run
    elif experiment == "discount" and len(runs):
        written.append(plots.plot_discount(runs, out / "discount.png"))
    text = [f"# {experiment}\n"]
    text += [f"- {note}\n" for note in notes]
    text += ["\n", summary_table(runs) if len(runs) else "(no runs)\n", extra]
    write_text(out / f"{experiment}.md", "".join(text))
    written.append(out / f"{experiment}.md")
    return written


# ---------------------------------------------------------------------- experiments
def run_experiment(
    experiment: str,
    preset: Preset,
    out: Path,
    algorithms: Sequence[str] | None = None,
    storage: str | None = None,
    n_jobs: int = 1,
    progress: bool = True,
    report_only: bool = False,
) -> dict[str, Any]:
    """Run one experiment's grid and write its outputs.

    :param report_only: run nothing: write the outputs from the results already in ``out``
        and ``storage`` (e.g. on one machine while others still work on the grid).

    :return: ``{"records": {key: record}, "pending": [keys], "files": [paths]}``.
    """
    out = Path(out)
    if experiment == "transfer":
        return _transfer(preset, out, storage, n_jobs, progress, report_only, algorithms)
    if experiment == "model":
        files = [
            plots.plot_return_reward(UAVConfig.source(), out / "fig4_return_reward.png"),
            plots.plot_scenarios(
                {name: UAVConfig.scenario(name) for name in ("M_S", "M_T1", "M_T2")},
                out / "fig5_scenarios.png",
            ),
        ]
        return {"records": {}, "pending": [], "files": files}
    specs = build_grid(experiment, preset, algorithms)
    if report_only:
        records = collect(specs, out, storage or default_storage(out), experiment)
    else:
        records = run_grid(specs, out, experiment, storage, n_jobs, progress)
    ordered = [records[s.key] for s in specs if s.key in records]
    pending = [s.key for s in specs if s.key not in records]
    withheld = withheld_outputs(out, pending, report_only, experiment, len(specs))
    if withheld:
        return {"records": records, "pending": pending, "files": [], "withheld": withheld}
    if experiment in SWEEP_AXES:
        # The budgets of the learners that run: D3QL (also D3QL-TL's source) and D3QL-TL.
        ran = {s.algorithm for s in specs}
        budgets = ""
        if ran & {"d3ql", "d3ql_tl"}:
            budgets += f"D3QL {preset.sweep_steps} training slots, "
        if "d3ql_tl" in ran:
            budgets += f"D3QL-TL {preset.sweep_tl_steps} (its source: the D3QL run of the same "
            budgets += "setting and seed), "
        notes = [f"preset `{preset.name}`: {budgets}seeds {list(preset.sweep_seed_list)}, "
                 f"evaluation {preset.eval_slots} slots"]  # fmt: skip
    else:
        notes = [f"preset `{preset.name}`: {preset.train_steps} training slots per learner, "
                 f"seeds {list(preset.seeds)}, evaluation {preset.eval_slots} slots"]  # fmt: skip
    schemes = [a for a in SWEEP_TRANSFERS if any(s.algorithm == a for s in specs)]
    if experiment in SWEEP_AXES and schemes:
        notes.append(
            f"transfer schemes {', '.join(plots.label(a) for a in schemes)}: "
            f"{preset.transfer_train_steps} training slots each, from the D3QL model on M_S "
            f"({preset.train_steps} slots) of the same seed; "
            + ", ".join(f"{plots.label(a)} as {SWEEP_TRANSFERS[a]}" for a in schemes)
        )
    if pending:
        notes.append(f"{len(pending)} run(s) without a result yet (running elsewhere?)")
    files = write_outputs(experiment, ordered, out, notes)
    return {"records": records, "pending": pending, "files": files}


def _specs(
    experiment: str, preset: Preset, algorithms: Sequence[str] | None = None
) -> list[RunSpec]:
    """Every run of ``experiment`` (both scenarios for ``transfer``)."""
    if experiment == "transfer":
        return [
            s
            for k in sorted(transfer.SCENARIOS)
            for runs in transfer.build_grid(k, preset, algorithms).values()
            for s in runs
        ]
    return build_grid(experiment, preset, algorithms)


def _transfer(
    preset: Preset,
    out: Path,
    storage: str | None,
    n_jobs: int,
    progress: bool,
    report_only: bool,
    algorithms: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Fig. 11: both scenarios of :mod:`sb3_d3ql.experiments.transfer`, in ``out`` (only the
    schemes of ``algorithms``, if given)."""
    results = [
        transfer.run_scenario(k, preset, out, storage, n_jobs, progress, report_only, algorithms)
        for k in sorted(transfer.SCENARIOS)
    ]
    return {
        "records": {k: v for r in results for k, v in r["records"].items()},
        "pending": [k for r in results for k in r["pending"]],
        "files": [f for r in results for f in r["files"]],
        "withheld": {k: v for r in results for k, v in r.get("withheld", {}).items()},
    }


def main(argv: list[str]) -> int:
    """Entry point of ``sb3-d3ql reproduce``."""
    parser = argparse.ArgumentParser(
        prog="sb3-d3ql reproduce",
        description="Reproduce the paper's evaluation (Section V): CSV, PNG and Markdown per "
        "figure. Reruns skip the runs already in the output.",
    )
    parser.add_argument("name", choices=[*EXPERIMENTS, "all"], help="experiment (figure)")
    parser.add_argument("--preset", default="quick", choices=sorted(PRESETS),
                        help="budgets and seeds (default: quick, small budgets)")  # fmt: skip
    parser.add_argument(
        "--seeds", type=seed_type, nargs="+", help="seeds of the learner runs (the sweeps' too)"
    )
    parser.add_argument(
        "--train-steps",
        type=int_in_range(1),
        help="training slots of every learner, D3QL-TL of the sweeps and the transfer targets "
        "included (unless the next two flags say otherwise)",
    )
    parser.add_argument(
        "--sweep-train-steps",
        type=int_in_range(1),
        help="training slots of the sweeps' learners (D3QL-TL included)",
    )
    parser.add_argument(
        "--transfer-train-steps",
        type=int_in_range(1),
        help="training slots of each transfer-target learner",
    )
    parser.add_argument("--eval-slots", type=int_in_range(1), help="override the evaluation slots")
    parser.add_argument(
        "--curve-eval-slots", type=int_in_range(1), help="slots per learning-curve point"
    )
    parser.add_argument("--algorithms", nargs="+", choices=algorithm_names(),
                        help="run only these algorithms")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("results"),
                        help="output directory (default: results)")  # fmt: skip
    parser.add_argument("--storage", help="Optuna storage shared by the workers "
                        "(default: sqlite in OUT); e.g. postgresql://user@host/db")  # fmt: skip
    add_n_jobs(parser, help="worker processes on this machine")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing; write the outputs from the results so far")  # fmt: skip
    parser.epilog = EXIT_CODES
    args = parser.parse_args(argv)
    check_unique_seeds(parser, args.seeds)
    check_config_dir(parser)
    overrides: dict[str, Any] = {}
    if args.seeds:
        overrides["seeds"], overrides["sweep_seeds"] = tuple(args.seeds), None
    if args.train_steps is not None or args.sweep_train_steps is not None:
        overrides["sweep_tl_train_steps"] = None  # D3QL-TL of the sweeps: the sweeps' budget
    if args.train_steps is not None:
        overrides["transfer_train_steps"] = args.train_steps
    for name in ("train_steps", "sweep_train_steps", "transfer_train_steps", "eval_slots",
                 "curve_eval_slots"):  # fmt: skip
        if getattr(args, name) is not None:
            overrides[name] = getattr(args, name)
    try:
        preset = get_preset(args.preset).replace(**overrides)
    except ValueError as error:
        parser.error(str(error))
    check_output(parser, args.out, args.storage)
    names = EXPERIMENTS if args.name == "all" else (args.name,)
    if args.algorithms and args.name == "model":
        parser.error("--algorithms does not apply to model, which trains nothing")
    if args.algorithms:
        candidates = {n for n in names if n != "model"}
        empty = {n for n in candidates if not _specs(n, preset, args.algorithms)}
        if empty and (args.name != "all" or empty == candidates):
            runs = sorted({s.algorithm for n in empty for s in _specs(n, preset)})
            parser.error(f"--algorithms {' '.join(args.algorithms)}: {args.name} runs none of "
                         f"them; its algorithms: {' '.join(runs)}")  # fmt: skip
        names = tuple(n for n in names if n not in empty)
    incomplete = False
    for name in names:
        try:
            result = run_experiment(
                name, preset, args.out, args.algorithms, args.storage, args.n_jobs,
                not args.no_progress, args.report_only,
            )  # fmt: skip
        except (StorageError, KeptEntriesError) as error:
            parser.error(str(error))
        for path in result["files"]:
            print(f"[{name}] wrote {path}")
        if result["pending"]:
            print_pending(name, args.out, result)
            incomplete = True
    return 1 if incomplete else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
