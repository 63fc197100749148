"""``sb3-d3ql evaluate`` and ``sb3-d3ql baselines``: the UAV metrics of every policy, one table.

``evaluate`` is the project's main job: it trains D3QL with the shipped rl-zoo3 settings
(``zoo_configs/d3ql.yml``, through ``sb3-d3ql train``) and tabular Q-learning (the paper's
Algorithm 1 defaults) on a scenario, solves the scenario exactly, and prints one Markdown table:
the exact optimum (average reward, and the gamma = 0.9 discounted optimum's policy), the NoRA
optimum, the fixed speeds and the two learners, with the ratio of each to the exact optimum.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from envs import ENV_IDS, UAVConfig, evaluate, fixed_speed_policies, solve

#: The paper's training budget (steps), for Q-learning when ``--budget`` is not given.
PAPER_BUDGET = 150_000

#: Scenario name -> registered Gymnasium id.
SCENARIO_IDS = {scenario: env_id for env_id, scenario in ENV_IDS.items()}

HEADER = (
    "| policy | avg reward/slot | ratio to optimum | throughput (pkt/slot) | energy (units/slot) "
    "| voluntary returns | forced returns | mean energy at return |\n"
    "|---|---|---|---|---|---|---|---|"
)


def table_row(name: str, result: Any, optimum: float) -> str:
    """One Markdown row of :data:`HEADER` for an :class:`envs.EvaluationResult`."""
    return (
        f"| {name} | {result.average_reward:.4f} | {result.average_reward / optimum:.3f} | "
        f"{result.throughput:.4f} | {result.energy_per_slot:.3f} | {result.voluntary_returns} | "
        f"{result.forced_returns} | {result.mean_energy_at_return:.1f} |"
    )


def train_d3ql(
    env_id: str, max_slots: int | None, seed: int, log_folder: Path, progress: bool = True
) -> Any:
    """Train D3QL with the shipped zoo entry through the one runner (reused if already trained
    with the same budget and seed in ``log_folder``); return the loaded model (a model trained
    on decisions replays them per slot in its ``predict``)."""
    from sb3_d3ql.experiments.zoo_run import ZooRun, load_model, train

    budget = "entry" if max_slots is None else str(max_slots)
    run = ZooRun(
        "d3ql",
        env_id,
        seed,
        log_folder / f"evaluate_{env_id}_seed{seed}_slots-{budget}",
        max_slots=max_slots,
        progress=progress,
    )
    return load_model("d3ql", train(run))


def train_q_learning(config: UAVConfig, budget: int, seed: int, progress: bool = True) -> Any:
    """Tabular Q-learning with the paper's defaults (beta 0.1, gamma 0.9, epsilon 1 -> 0.01)."""
    from envs import UAVDataCollectionEnv
    from sb3_d3ql import QLearning

    model = QLearning("TabularPolicy", UAVDataCollectionEnv(config), seed=seed)
    return model.learn(budget, progress_bar=progress)


def evaluate_main(argv: list[str]) -> int:
    """Train, solve, evaluate and print the comparison table (see the module docstring)."""
    parser = argparse.ArgumentParser(prog="sb3-d3ql evaluate", description=__doc__)
    parser.add_argument("--scenario", default="M_S", choices=sorted(SCENARIO_IDS))
    parser.add_argument(
        "--budget",
        type=int,
        default=None,
        help="training slots of each learner (default: the D3QL entry's slot budget, and "
        "1.5e5 for Q-learning)",
    )
    parser.add_argument("--n-slots", type=int, default=50_000, help="evaluation slots")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--log-folder",
        type=Path,
        default=Path("logs"),
        help="where sb3-d3ql train writes the D3QL run",
    )
    parser.add_argument(
        "--d3ql-model",
        type=Path,
        default=None,
        help="evaluate this saved D3QL model instead of training one",
    )
    parser.add_argument(
        "--quick", action="store_true", help="smoke run: 3000 training slots, 5000 evaluation slots"
    )
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    args = parser.parse_args(argv)
    if args.quick:
        args.budget, args.n_slots = args.budget or 3_000, min(args.n_slots, 5_000)
    if args.budget is not None and args.budget < 1:
        parser.error(f"--budget must be >= 1 slot, got {args.budget}")
    config = UAVConfig.scenario(args.scenario)
    env_id = SCENARIO_IDS[args.scenario]
    rows: list[tuple[str, Any]] = []

    def run(name: str, policy: Any, cfg: UAVConfig = config) -> None:
        rows.append((name, evaluate(policy, cfg, n_slots=args.n_slots, seed=args.seed)))

    started = time.perf_counter()
    phases: list[tuple[str, float]] = []

    def phase(name: str, since: float) -> float:
        now = time.perf_counter()
        phases.append((name, now - since))
        print(f"[{name}: {now - since:.0f} s]", flush=True)
        return now

    optimum = solve(config)
    discounted = solve(config, "discounted", gamma=0.9)
    nora = config.replace(allow_return=False)
    nora_optimum = solve(nora)
    mark = phase("exact solutions", started)
    run("exact optimum (average reward)", optimum.policy)
    run("exact optimum, discounted gamma=0.9", discounted.policy)
    run("exact optimum without return (NoRA)", nora_optimum.policy, nora)
    for name, policy in fixed_speed_policies(config).items():
        run(f"always {name} speed", policy)
    mark = phase("evaluation of the exact and fixed-speed policies", mark)
    if args.d3ql_model is not None:
        from sb3_d3ql import D3QL

        d3ql = D3QL.load(args.d3ql_model, device="cpu")
        label = f"D3QL ({args.d3ql_model})"
    else:
        d3ql = train_d3ql(env_id, args.budget, args.seed, args.log_folder, args.progress)
        label = f"D3QL ({d3ql.num_timesteps} decisions, zoo entry)"
        mark = phase("D3QL training", mark)
    run(label, d3ql)
    q_budget = args.budget or PAPER_BUDGET
    q_learning = train_q_learning(config, q_budget, args.seed, args.progress)
    mark = phase("Q-learning training", mark)
    run(f"Q-learning ({q_budget} slots)", q_learning)
    phase("evaluation of the learners", mark)
    print(
        f"\n{args.scenario}: exact optimum gain {optimum.gain:.4f} reward/slot; "
        f"each policy evaluated over {args.n_slots} slots from s=0, e=E (seed {args.seed})\n"
    )
    print(HEADER)
    for name, result in rows:
        print(table_row(name, result, optimum.gain))
    print(
        f"\n({time.perf_counter() - started:.0f} s: "
        + ", ".join(f"{name} {seconds:.0f} s" for name, seconds in phases)
        + ")"
    )
    return 0


def baselines_main(argv: list[str]) -> int:
    """Print the fixed-speed baselines' metrics on one scenario (no training, no solver)."""
    parser = argparse.ArgumentParser(prog="sb3-d3ql baselines")
    parser.add_argument("--scenario", default="M_S", choices=sorted(SCENARIO_IDS))
    parser.add_argument("--n-slots", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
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
