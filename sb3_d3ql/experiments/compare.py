"""``sb3-d3ql evaluate`` and ``sb3-d3ql baselines``: the UAV metrics of every policy, one table.

``evaluate`` is the project's main job: through the one runner
(:func:`sb3_d3ql.experiments.runners.execute`) it trains D3QL and tabular Q-learning with their
shipped zoo entries (``zoo_configs/d3ql.yml``, ``zoo_configs/qlearning.yml``: the paper's
Algorithm 1 values) on a scenario, solves the scenario exactly, and prints one Markdown table:
the exact optimum (average reward, and the gamma = 0.9 discounted optimum's policy), the NoRA
optimum, the fixed speeds and the two learners, with the ratio of each to the exact optimum.
Every policy is scored over ``--n-slots`` slots from ``s = 0, e = E`` with the runner's
evaluation seed (``--seed`` + ``runners.EVAL_SEED_OFFSET``).
"""

from __future__ import annotations

import argparse
import time
import zipfile
from pathlib import Path
from typing import Any

from envs import ENV_IDS, UAVConfig, evaluate, fixed_speed_policies
from envs.evaluation import check_policy
from sb3_d3ql import zoo
from sb3_d3ql.common.files import check_log_folder
from sb3_d3ql.experiments import runners
from sb3_d3ql.experiments.options import check_config_dir, int_in_range, seed_type
from sb3_d3ql.experiments.presets import PAPER_GAMMA
from sb3_d3ql.experiments.runners import EVAL_SEED_OFFSET, ZOO_ENV_ID, RunContext, RunSpec

#: Scenario name -> registered Gymnasium id.
SCENARIO_IDS = {scenario: env_id for env_id, scenario in ENV_IDS.items()}

HEADER = (
    "| policy | avg reward/slot | ratio to optimum | throughput (pkt/slot) | energy (units/slot) "
    "| voluntary returns | forced returns | mean energy at return |\n"
    "|---|---|---|---|---|---|---|---|"
)

#: The rows of the table: (phase, algorithm of the runner, label).
ROWS = (
    ("exact solutions", "optimum", "exact optimum (average reward)"),
    ("exact solutions", "optimum_discounted", f"exact optimum, discounted gamma={PAPER_GAMMA}"),
    ("exact solutions", "optimum_nora", "exact optimum without return (NoRA)"),
    ("fixed speeds", "lowest", "always lowest speed"),
    ("fixed speeds", "middle", "always middle speed"),
    ("fixed speeds", "highest", "always highest speed"),
    ("D3QL training", "d3ql", "D3QL"),
    ("Q-learning training", "q_learning", "Q-learning"),
)


def table_row(name: str, result: Any, optimum: float) -> str:
    """One Markdown row of :data:`HEADER` for an :class:`envs.EvaluationResult` or a record of
    the runner (the same metric names)."""
    get = result.get if isinstance(result, dict) else lambda key: getattr(result, key)
    return (
        f"| {name} | {get('average_reward'):.4f} | {get('average_reward') / optimum:.3f} | "
        f"{get('throughput'):.4f} | {get('energy_per_slot'):.3f} | {get('voluntary_returns')} | "
        f"{get('forced_returns')} | {get('mean_energy_at_return'):.1f} |"
    )


def learner_budget(algorithm: str) -> int:
    """A learner's budget from its zoo entry: the slot budget, else ``n_timesteps`` (slots of
    the per-slot env)."""
    entry = zoo.entry(runners.get_algorithm(algorithm).zoo_algo, ZOO_ENV_ID)
    budget = zoo.slot_budget(entry)
    return int(budget if budget is not None else float(entry["n_timesteps"]))


def evaluate_main(argv: list[str]) -> int:
    """Train, solve, evaluate and print the comparison table (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="sb3-d3ql evaluate", description=__doc__)
    parser.add_argument("--scenario", default="M_S", type=str.upper, choices=sorted(SCENARIO_IDS))
    parser.add_argument(
        "--budget",
        type=int_in_range(1),
        default=None,
        help="training slots of each learner (default: each zoo entry's budget, 1.5e5 slots)",
    )
    parser.add_argument(
        "--n-slots",
        type=int_in_range(1),
        default=None,
        help="evaluation slots (default 50 000; 5 000 with --quick)",
    )
    parser.add_argument(
        "--seed",
        type=seed_type,
        default=0,
        help="training seed of the learners (default 0); the evaluation's arrivals use it "
        "plus 10 000",
    )
    parser.add_argument(
        "--log-folder",
        type=Path,
        default=Path("logs"),
        help="folder of the trained models, one zoo run per training "
        "(<digest>/<algo>/UAVDataCollection-v0_1/UAVDataCollection-v0.zip); a rerun reuses them",
    )
    parser.add_argument(
        "--d3ql-model",
        type=Path,
        default=None,
        help="evaluate this saved D3QL model (PATH or PATH.zip, as SB3 loads it) instead of "
        "training one",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="smoke run: 3000 training slots, 5000 evaluation slots "
        "(unless --budget, --n-slots say otherwise)",
    )
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args(argv)
    check_config_dir(parser)
    try:
        check_log_folder(args.log_folder, flag="--log-folder")
    except ValueError as error:
        parser.error(str(error))
    if args.quick:  # (only the values not given)
        args.budget, args.n_slots = args.budget or 3_000, args.n_slots or 5_000
    args.n_slots = args.n_slots or 50_000
    model = None
    if args.d3ql_model is not None:  # load it now: a bad path fails before the exact solves
        from sb3_d3ql.d3ql import D3QL

        path = args.d3ql_model
        if not path.is_file() and Path(f"{path}.zip").is_file():
            path = Path(f"{path}.zip")  # the zoo keeps a folder of the same name beside it
        if not path.is_file():
            parser.error(f"--d3ql-model {path}: no such file (nor {path}.zip)")
        try:
            model = D3QL.load(path, device="cpu")
        except (ValueError, KeyError, zipfile.BadZipFile) as error:
            parser.error(f"--d3ql-model {path}: not a model saved by D3QL ({error})")
    config = UAVConfig.scenario(args.scenario)
    if model is not None:
        try:
            check_policy(model, config)
        except ValueError as error:
            parser.error(f"--d3ql-model {args.d3ql_model} on {args.scenario}: {error}")
    context = RunContext(args.log_folder, progress=args.progress)
    started = time.perf_counter()
    records: list[tuple[str, dict[str, Any]]] = []
    phases: dict[str, float] = {}
    saved: Path | None = None
    for index, (phase, algorithm, label) in enumerate(ROWS):
        since = time.perf_counter()
        if algorithm == "d3ql" and model is not None:
            phase = "D3QL model scored"  # (not trained)
            result = evaluate(
                model, config, n_slots=args.n_slots, seed=args.seed + EVAL_SEED_OFFSET
            )
            records.append((f"D3QL ({args.d3ql_model})", result.as_dict()))
        else:
            learner = runners.get_algorithm(algorithm).learner
            budget = (args.budget or learner_budget(algorithm)) if learner else 0
            spec = RunSpec("evaluate", algorithm, args.seed, budget=budget,
                           eval_slots=args.n_slots, scenario=args.scenario)  # fmt: skip
            record = runners.execute(spec, context)
            if algorithm == "d3ql":
                saved = runners.model_path(spec, context)
            if learner:
                steps = record["model_steps"]
                decisions = f", {steps} decisions" if steps != record["training_slots"] else ""
                # The slots trained: the last decision may run past the budget.
                label = f"{label} ({record['training_slots']} slots{decisions})"
            records.append((label, record))
        phases[phase] = phases.get(phase, 0.0) + time.perf_counter() - since
        if index + 1 == len(ROWS) or ROWS[index + 1][0] != phase:
            print(f"[{phase}: {phases[phase]:.0f} s]", flush=True)
    optimum = records[0][1]["exact_gain"]
    print(
        f"\n{args.scenario}: exact optimum gain {optimum:.4f} reward/slot; each policy evaluated "
        f"over {args.n_slots} slots from s=0, e=E (seed {args.seed + EVAL_SEED_OFFSET})\n"
    )
    print(HEADER)
    for name, record in records:
        print(table_row(name, record, optimum))
    print(
        f"\n({time.perf_counter() - started:.0f} s: "
        + ", ".join(f"{name} {seconds:.0f} s" for name, seconds in phases.items())
        + ")"
    )
    if saved is not None:
        print(f"D3QL model: {saved} (`--d3ql-model {saved}` scores it again)")
    return 0


def baselines_main(argv: list[str]) -> int:
    """Print the fixed-speed baselines' metrics on one scenario (no training, no solver)."""
    parser = argparse.ArgumentParser(
        prog="sb3-d3ql baselines",
        description="The fixed-speed baselines' metrics on one scenario, each policy scored "
        "over one continuing episode from s = 0, e = E (envs.evaluate): no training, no solver.",
    )
    parser.add_argument("--scenario", default="M_S", type=str.upper, choices=sorted(SCENARIO_IDS),
                        help="M_S (default), M_T1 or M_T2")  # fmt: skip
    parser.add_argument("--n-slots", type=int_in_range(1), default=100_000,
                        help="slots of the episode (default 100 000)")  # fmt: skip
    parser.add_argument("--seed", type=seed_type, default=0,
                        help="seed of the packet arrivals (default 0)")  # fmt: skip
    args = parser.parse_args(argv)
    config = UAVConfig.scenario(args.scenario)
    print("| policy | avg reward/slot | throughput (pkt/slot) | energy/slot | forced returns |")
    print("|---|---|---|---|---|")
    for name, policy in fixed_speed_policies(config).items():
        r = evaluate(policy, config, n_slots=args.n_slots, seed=args.seed)
        print(
            f"| {name} speed | {r.average_reward:.4f} | {r.throughput:.4f} | "
            f"{r.energy_per_slot:.4f} | {r.forced_returns} |"
        )
    return 0
