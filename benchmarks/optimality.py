"""Optimality ratio (average reward per slot / exact optimum) of D3QL, D3QL-TL, DQN and QR-DQN.

Each run is a run of the one runner (:func:`sb3_d3ql.experiments.runners.execute`, in a fresh
child process with one torch thread, ``--n-jobs`` at a time): its shipped rl-zoo3 entry
(``zoo_configs/<algo>.yml``) trains on the scenario of ``--scenario`` (config overrides of the
zoo id), then the final model is scored per slot with ``envs.evaluate`` over ``--eval-slots``
slots from ``s = 0, e = E``. D3QL-TL is the runner's transfer learner: on ``M_S``, experience
transfer from the D3QL run of the same seed and setting (``d3ql_tl``); on a target
(``--scenario M_T1|M_T2``), ``--transfer-mode`` transfer (``tl_experience``, ``tl_policy``,
``tl_hybrid``) from the D3QL run on ``M_S`` of the same seed, of ``--n-experiences`` experiences
within ``runners.TL_RADIUS`` metres of the station.

Prints, per algorithm, the median and spread (min..max) of the ratio over seeds, the training
slots, the slots to first reach 90% of the optimum (the learning curve's ``--curve-points``
greedy evaluations), the ratio at the paper's budget (the last curve point at or before it),
and each run's training wall time and peak memory. Unless ``--no-reference``, one SB3 DQN run
(its zoo entry, per slot) of as many slots as the D3QL budget runs in the same invocation, alone,
and the table gives each wall time as a ratio to it. Every run's row goes to
``<out>/optimality.csv`` (merged with the rows of earlier invocations: one row per algorithm
and seed).

Run: ``python benchmarks/optimality.py --seeds 0 1 2 3 4 [--algos d3ql d3ql_tl dqn qrdqn]
[--max-slots 150000] [--source-slots 150000] [--n-jobs 2] [--out runs/optimality]
[--params KEY:VALUE ...]``.
Reruns reuse the models in ``<out>/models`` (their wall time is that of the training that made
them).
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import statistics
import time
from pathlib import Path
from typing import Any

import yaml

from envs import UAVConfig, solve
from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.experiments import runners
from sb3_d3ql.experiments.compare import learner_budget
from sb3_d3ql.experiments.options import add_n_jobs
from sb3_d3ql.experiments.presets import PAPER_BUDGET
from sb3_d3ql.experiments.runners import RunContext, RunSpec
from sb3_d3ql.experiments.tables import FAIL_RATIO

#: The learners this benchmark compares (the runner's names).
ALGORITHMS = ("d3ql", "d3ql_tl", "dqn", "qrdqn")
#: ``--transfer-mode`` -> the runner's transfer learner on a target scenario.
TRANSFER = {"experience": "tl_experience", "policy": "tl_policy", "hybrid": "tl_hybrid"}


def parse_params(items: list[str]) -> dict[str, Any]:
    """``KEY:VALUE`` overrides, values read as YAML (``0.5``, ``true``, ``[64, 64]``)."""
    params = {}
    for item in items:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ValueError(f"--params takes KEY:VALUE items, got {item!r}")
        params[key] = yaml.safe_load(value)
    return params


def make_spec(args: argparse.Namespace, algo: str, seed: int) -> RunSpec:
    """The runner's spec of benchmark algorithm ``algo`` and ``seed``."""
    d3ql = algo in ("d3ql", "d3ql_tl")
    algorithm = algo
    if algo == "d3ql_tl" and args.scenario != "M_S":
        algorithm = TRANSFER[args.transfer_mode]
    budget = (args.max_slots or learner_budget("d3ql")) if d3ql else args.budget_dqn
    tl = algorithm.startswith(("tl_", "d3ql_tl"))
    return RunSpec(
        "optimality",
        algorithm,
        seed,
        budget=budget,
        eval_slots=args.eval_slots,
        curve_points=args.curve_points,
        curve_eval_slots=args.curve_eval_slots,
        hyperparameters=tuple(sorted(args.params.items())) if d3ql else (),
        scenario=args.scenario,
        n_experiences=args.n_experiences if tl and args.transfer_mode != "policy" else 0,
        source_budget=(args.source_slots or args.max_slots or learner_budget("d3ql")) if tl else 0,
    )


def measure(algo: str, record: dict[str, Any], optimum: float) -> dict[str, Any]:
    """The benchmark's row of a finished run: its record plus the optimality figures."""
    curve = record["curve"]
    hit = [slots for slots, reward in curve if reward / optimum >= FAIL_RATIO]
    within = [reward for slots, reward in curve if slots <= PAPER_BUDGET]
    return {
        "algo": algo,
        "seed": record["seed"],
        "setting": record["setting"],
        "ratio": record["average_reward"] / optimum,
        "average_reward": record["average_reward"],
        "model_steps": record["model_steps"],
        "training_slots": record["training_slots"],
        "slots_to_90": hit[0] if hit else "",
        "ratio_at_paper_budget": within[-1] / optimum if within else "",
        "voluntary_returns": record["voluntary_returns"],
        "forced_returns": record["forced_returns"],
        "train_seconds": record["train_seconds"],
        "peak_memory_mib": record["peak_memory_mib"],
    }


def write_rows(path: Path, rows: list[dict]) -> None:
    """Merge ``rows`` into the CSV at ``path``: a row replaces the earlier row of its
    (setting, algorithm, seed), rows of other runs stay (an invocation for one seed or one
    scenario keeps the others'). Written atomically (``atomic_write_text``): a crash never
    leaves half a file."""

    def key(row: dict) -> tuple[str, str, str]:
        return str(row.get("setting", "")), str(row["algo"]), str(row["seed"])

    merged: dict[tuple[str, str, str], dict] = {}
    if path.is_file():
        with open(path, newline="") as f:
            merged = {key(r): r for r in csv.DictReader(f)}
    merged.update({key(r): r for r in rows})
    fields = list(rows[0]) + [k for r in merged.values() for k in r if k not in rows[0]]
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(dict.fromkeys(fields)), restval="")
    writer.writeheader()
    writer.writerows(merged.values())
    atomic_write_text(path, text.getvalue())


def _median(values: list[Any], fmt: str) -> str:
    known = [v for v in values if v != "" and not (isinstance(v, float) and math.isnan(v))]
    return format(statistics.median(known), fmt) if known else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=list(ALGORITHMS), choices=ALGORITHMS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--scenario", default="M_S", choices=["M_S", "M_T1", "M_T2"])
    parser.add_argument("--transfer-mode", default="hybrid", choices=list(TRANSFER))
    parser.add_argument(
        "--budget-dqn", type=int, default=300_000, help="training slots of DQN and QR-DQN"
    )
    parser.add_argument(
        "--max-slots", type=int, default=None,
        help="training budget (slots) of D3QL and D3QL-TL instead of the entry's",
    )  # fmt: skip
    parser.add_argument("--eval-slots", type=int, default=50_000)
    parser.add_argument("--curve-points", type=int, default=11, help="greedy evaluations")
    parser.add_argument("--curve-eval-slots", type=int, default=10_000)
    parser.add_argument("--n-experiences", type=int, default=1_000)
    parser.add_argument(
        "--params", nargs="+", default=[], metavar="KEY:VALUE",
        help="overrides of the D3QL and D3QL-TL entry, values as YAML (e.g. gamma:0.995)",
    )  # fmt: skip
    parser.add_argument(
        "--source-slots", type=int, default=None,
        help="training slots of a transfer's source D3QL run (default: --max-slots, else the "
        "entry's)",
    )  # fmt: skip
    parser.add_argument(
        "--no-reference", dest="reference", action="store_false",
        help="skip the SB3 DQN reference run (the wall-time baseline)",
    )  # fmt: skip
    add_n_jobs(parser, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/optimality"))
    args = parser.parse_args()
    try:
        args.params = parse_params(args.params)
    except ValueError as error:
        parser.error(str(error))
    if args.source_slots is not None and args.source_slots < 1:
        parser.error(f"--source-slots must be >= 1, got {args.source_slots}")
    for name in ("eval_slots", "curve_points", "curve_eval_slots", "budget_dqn"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    args.out.mkdir(parents=True, exist_ok=True)
    context = RunContext(args.out / "models")
    optimum = solve(UAVConfig.scenario(args.scenario)).gain
    started = time.perf_counter()
    rows = []
    # A transfer learner trains its source first (reused if done): D3QL before D3QL-TL.
    stages = [[a for a in args.algos if a != "d3ql_tl"], [a for a in args.algos if a == "d3ql_tl"]]
    for stage in stages:
        jobs = [(a, s) for a in stage for s in args.seeds]
        specs = [make_spec(args, a, s) for a, s in jobs]
        records = runners.execute_many(specs, context, n_jobs=args.n_jobs)
        rows += [measure(a, r, optimum) for (a, _), r in zip(jobs, records, strict=True)]
    write_rows(args.out / "optimality.csv", rows)
    reference = None
    if args.reference:
        # One SB3 DQN run of the D3QL budget in slots, alone (the other runs are done).
        budget = args.max_slots or learner_budget("d3ql")
        spec = RunSpec("reference", "dqn", args.seeds[0], budget=budget, eval_slots=1_000)
        (reference,) = runners.execute_many([spec], RunContext(args.out / "reference"))
        print(
            f"reference: SB3 DQN (zoo entry, per slot), {budget} slots: "
            f"{reference['train_seconds']:.0f} s, peak {reference['peak_memory_mib']:.0f} MiB"
        )
    print(
        f"{args.scenario} exact optimum {optimum:.4f} reward/slot; {len(args.seeds)} seeds; "
        f"evaluation {args.eval_slots} slots; {time.perf_counter() - started:.0f} s\n"
    )
    print(
        "| algorithm | median ratio (final model) | min..max | median training slots "
        "| runs reaching 90%: median slots | median ratio at 1.5e5 slots "
        "| train wall time, s (median; per seed) | x DQN reference | peak MiB (max) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for algo in args.algos:
        mine = [r for r in rows if r["algo"] == algo]
        ratios = [r["ratio"] for r in mine]
        hit = [r["slots_to_90"] for r in mine if r["slots_to_90"] != ""]
        walls = [r["train_seconds"] for r in mine]
        wall = _median(walls, ".0f")
        times = (
            "nan" if reference is None or wall == "-"
            else f"{float(wall) / reference['train_seconds']:.2f}"
        )  # fmt: skip
        print(
            f"| {algo} | {statistics.median(ratios):.3f} | {min(ratios):.3f}..{max(ratios):.3f}"
            f" | {statistics.median(r['training_slots'] for r in mine):,.0f} | "
            f"{len(hit)}/{len(mine)}: {_median(hit, ',.0f')} | "
            f"{_median([r['ratio_at_paper_budget'] for r in mine], '.3f')} | "
            f"{wall}; {', '.join(f'{w:.0f}' for w in walls)} | {times} | "
            f"{max(r['peak_memory_mib'] for r in mine):.0f} |"
        )


if __name__ == "__main__":
    main()
