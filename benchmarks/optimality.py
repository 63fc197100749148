"""Optimality ratio (average reward per slot / exact optimum) of D3QL, D3QL-TL, DQN and QR-DQN.

Each algorithm trains with its shipped rl-zoo3 config (``zoo_configs/<algo>.yml``) through
``sb3-d3ql train`` (one subprocess per run, ``--jobs`` at a time), then its saved model is
evaluated with ``envs.evaluate`` over ``--eval-slots`` slots from ``s = 0, e = E`` (as a
per-slot policy: a run trained through ``envs.wrappers.DecisionWrapper`` is replayed with
``HoldPolicy``). D3QL-TL is the paper's main D3QL-TL: the same D3QL config plus experience
transfer of ``--n-experiences`` experiences within ``--radius`` metres of the station, taken
from the replay buffer of the D3QL run of the same seed (its learning phase on M_S).

Prints, per algorithm, the median and spread (min..max) of the ratio over seeds, the training
slots used, and the steps (model steps, from the zoo's periodic evaluations) to first reach
90% of the optimum. Every run's row goes to ``<out>/optimality.csv``.

Run: ``python benchmarks/optimality.py --seeds 0 1 2 3 4 [--algos d3ql d3ql-tl dqn qrdqn]
[--budget-dqn 300000] [--jobs 2] [--out runs/optimality]``. Reruns reuse finished runs.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from envs import UAVConfig, evaluate, solve
from sb3_d3ql.compare import per_slot_policy
from sb3_d3ql.zoo import config_dir

ENV_ID = "UAVDataCollection-v0"
CLASSES = {
    "d3ql": "sb3_d3ql:D3QL",
    "d3ql-tl": "sb3_d3ql:D3QL",
    "dqn": "stable_baselines3:DQN",
    "qrdqn": "sb3_contrib:QRDQN",
}


def run_dir(out: Path, algo: str, seed: int) -> Path:
    return out / f"{algo}_seed{seed}"


def finished_run(folder: Path, zoo_algo: str) -> Path | None:
    """The newest zoo run folder below ``folder`` that holds a saved model (a failed try leaves
    a folder without one), or ``None``."""
    runs = sorted(
        (folder / zoo_algo).glob(f"{ENV_ID}_*"), key=lambda p: int(p.name.rsplit("_", 1)[1])
    )
    done = [run for run in runs if (run / f"{ENV_ID}.zip").is_file()]
    return done[-1] if done else None


def tl_config(out: Path, seed: int, n_experiences: int, radius: float) -> Path:
    """A Python conf file: the shipped D3QL entry plus the near-station experience transfer."""
    source = finished_run(run_dir(out, "d3ql", seed), "d3ql") / "replay_buffer.pkl"
    path = out / f"d3ql-tl_seed{seed}.py"
    path.write_text(
        "import yaml\nfrom envs import UAVConfig\n"
        "from sb3_d3ql import NearStationSelector, TransferCallback\n"
        f"entry = yaml.safe_load(open({str(config_dir() / 'd3ql.yml')!r}))[{ENV_ID!r}]\n"
        "callbacks = entry.get('callback') or []\n"
        "callbacks = callbacks if isinstance(callbacks, list) else [callbacks]\n"
        "entry['callback'] = callbacks + [TransferCallback(\n"
        f"    experiences={str(source)!r}, mode='experience', n_experiences={n_experiences},\n"
        f"    selector=NearStationSelector.from_config(UAVConfig.source(), radius={radius}))]\n"
        f"hyperparams = {{{ENV_ID!r}: entry}}\n"
    )
    return path


def train(algo: str, seed: int, args: argparse.Namespace) -> Path:
    """Train one run (skipped when its model exists); return the zoo's run folder."""
    folder = run_dir(args.out, algo, seed)
    zoo_algo = "d3ql" if algo == "d3ql-tl" else algo
    run = finished_run(folder, zoo_algo)
    if run is not None:
        return run
    cmd = [
        sys.executable,
        "-m",
        "sb3_d3ql.train",
        "--algo",
        zoo_algo,
        "--env",
        ENV_ID,
        "--seed",
        str(seed),
        "-f",
        str(folder),
        "--eval-freq",
        str(args.eval_freq_dqn if algo in ("dqn", "qrdqn") else args.eval_freq),
        "--num-threads",
        "1",
        "--verbose",
        "0",
    ]
    if algo in ("dqn", "qrdqn"):
        cmd += ["-n", str(args.budget_dqn)]
    elif args.budget_d3ql is not None:
        cmd += ["-n", str(args.budget_d3ql)]
    if algo == "d3ql":
        cmd += ["--save-replay-buffer"]
    if args.params and algo in ("d3ql", "d3ql-tl"):
        cmd += ["-params", *args.params]
    if algo == "d3ql-tl":
        cmd += ["--conf-file", str(tl_config(args.out, seed, args.n_experiences, args.radius))]
    log = folder.with_suffix(".log")
    folder.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, check=True)
    return finished_run(folder, zoo_algo)


def measure(algo: str, seed: int, run: Path, optimum: float, args: argparse.Namespace) -> dict:
    import importlib

    module, name = CLASSES[algo].split(":")
    model = getattr(importlib.import_module(module), name).load(run / f"{ENV_ID}.zip", device="cpu")
    config = UAVConfig.source()
    policy = per_slot_policy(model, run / ENV_ID, config)
    result = evaluate(policy, config, n_slots=args.eval_slots, seed=1000 + seed)
    # The zoo's best checkpoint (chosen on its own evaluation episodes), scored afresh here.
    best_ratio = ""
    if (run / "best_model.zip").is_file():
        best = type(model).load(run / "best_model.zip", device="cpu")
        best_policy = per_slot_policy(best, run / ENV_ID, config)
        best_ratio = (
            evaluate(best_policy, config, n_slots=args.eval_slots, seed=2000 + seed).average_reward
            / optimum
        )
    slots = 0
    for monitor in run.glob("*.monitor.csv"):
        with open(monitor) as f:
            slots += sum(
                int(row["l"])
                for row in csv.DictReader(line for line in f if not line.startswith("#"))
            )
    to_90 = ""
    evaluations = run / "evaluations.npz"
    if evaluations.is_file():
        data = np.load(evaluations)
        hit = np.flatnonzero(data["results"].mean(axis=1) >= 0.9 * optimum)
        to_90 = int(data["timesteps"][hit[0]]) if hit.size else ""
    return {
        "algo": algo,
        "seed": seed,
        "ratio": result.average_reward / optimum,
        "best_checkpoint_ratio": best_ratio,
        "average_reward": result.average_reward,
        "model_steps": model.num_timesteps,
        "training_slots": slots,
        "steps_to_90": to_90,
        "voluntary_returns": result.voluntary_returns,
        "forced_returns": result.forced_returns,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--algos", nargs="+", default=["d3ql", "d3ql-tl", "dqn", "qrdqn"], choices=list(CLASSES)
    )
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument(
        "--budget-dqn",
        type=int,
        default=300_000,
        help="training slots of DQN and QR-DQN (D3QL: its zoo n_timesteps)",
    )
    parser.add_argument(
        "--budget-d3ql",
        type=int,
        default=None,
        help="decisions of D3QL and D3QL-TL (default: the zoo's n_timesteps)",
    )
    parser.add_argument("--eval-slots", type=int, default=50_000)
    parser.add_argument("--eval-freq", type=int, default=2_000, help="D3QL: decisions")
    parser.add_argument("--eval-freq-dqn", type=int, default=30_000, help="DQN, QR-DQN: slots")
    parser.add_argument("--n-experiences", type=int, default=1_000)
    parser.add_argument("--radius", type=float, default=20.0)
    parser.add_argument(
        "--params",
        nargs="+",
        default=[],
        metavar="KEY:VALUE",
        help="rl-zoo -params overrides of the D3QL and D3QL-TL entry (e.g. al_alpha:0.5), "
        "to measure a lever; use another --out for each setting",
    )
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/optimality"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    optimum = solve(UAVConfig.source()).gain
    started = time.perf_counter()
    # D3QL-TL needs the D3QL run of its seed: train D3QL first.
    order = [a for a in args.algos if a != "d3ql-tl"] + [a for a in args.algos if a == "d3ql-tl"]
    if "d3ql-tl" in order and "d3ql" not in order:
        order.insert(0, "d3ql")
    rows = []
    for stage in (["d3ql", "dqn", "qrdqn"], ["d3ql-tl"]):
        jobs = [(a, s) for a in order if a in stage for s in args.seeds]
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            runs = list(pool.map(lambda job: (*job, train(*job, args)), jobs))
        rows += [measure(a, s, run, optimum, args) for a, s, run in runs]
    with open(args.out / "optimality.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(
        f"M_S exact optimum {optimum:.4f} reward/slot; {len(args.seeds)} seeds; "
        f"evaluation {args.eval_slots} slots; {time.perf_counter() - started:.0f} s\n"
    )
    print(
        "| algorithm | median ratio (final model) | min..max | median ratio (best checkpoint) "
        "| median training slots | model steps to 90% |"
    )
    print("|---|---|---|---|---|---|")
    for algo in order:
        mine = [r for r in rows if r["algo"] == algo]
        ratios = [r["ratio"] for r in mine]
        hits = [r["steps_to_90"] for r in mine if r["steps_to_90"] != ""]
        best = [r["best_checkpoint_ratio"] for r in mine if r["best_checkpoint_ratio"] != ""]
        print(
            f"| {algo} | {statistics.median(ratios):.3f} | {min(ratios):.3f}..{max(ratios):.3f}"
            f" | {f'{statistics.median(best):.3f}' if best else '-'}"
            f" | {statistics.median(r['training_slots'] for r in mine):,.0f} | "
            f"{len(hits)}/{len(mine)} runs; median {statistics.median(hits) if hits else '-'} |"
        )


if __name__ == "__main__":
    main()
