"""``sb3-d3ql transfer``: the paper's transfer-learning scenarios (Section V-B, Fig. 9).

A source D3QL learns ``M_S`` for ``source_budget`` steps (paper: 1.5e5); its Q-network and its
experiences gathered near the charging station are then transferred to a new D3QL learning a
target MDP, and every variant's learning curve (greedy average reward per slot, evaluated
every ``eval_freq`` steps on the target) is compared with learning from scratch.

- Scenario 1, target ``M_T1`` (trajectory changed): no transfer, ET with 50/100/1000
  experiences, PT, hybrid with 50/100/1000.
- Scenario 2, target ``M_T2`` (arrival probabilities changed): no transfer, ET-1000, PT,
  hybrid-1000.

Outputs in ``--out``: ``scenario<k>_curves.csv`` (one row per variant, seed and evaluation),
``scenario<k>_curves.png`` (mean over seeds), ``scenario<k>_metrics.md`` (the TL metrics of
each variant against no transfer, from the seed-mean curves) and the source's
``source_seed<s>.zip`` / ``source_seed<s>_experiences.npz`` (reused when present and made with
the same settings, so scenario 2 reuses scenario 1's source).

D3QL hyperparameters: the ``UAVDataCollection-v0`` entry of ``zoo_configs/d3ql.yml`` when
present, else :data:`PAPER_HYPERPARAMETERS`; ``--gamma`` etc. override both.

The main D3QL-TL of Section V (experience transfer of the near-station experiences gathered
while D3QL and Q-learning learn ``M_S``) is :func:`d3ql_tl_callback`.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import pathlib
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym

import envs
from envs import UAVConfig, evaluate, fixed_speed_policies
from sb3_d3ql.common.files import atomic_write_bytes
from sb3_d3ql.learning_curve import LearningCurveCallback
from sb3_d3ql.transfer import (
    LearningCurve,
    NearStationSelector,
    TransferCallback,
    asymptotic_gain,
    export_experiences,
    jump_start,
    time_to_threshold,
)
from sb3_d3ql.transfer.experiences import ExperienceSource

#: Paper Section V-A: learning rate 1e-4, target network update every 1e4 steps, discount 0.9,
#: epsilon from 1 to 0.01. ``learning_starts=0``: Algorithm 2 trains from its first step, so
#: transferred experiences are used at once. The rest are SB3's DQN defaults.
PAPER_HYPERPARAMETERS: dict[str, Any] = {
    "learning_rate": 1e-4,
    "target_update_interval": 10_000,
    "gamma": 0.9,
    "exploration_initial_eps": 1.0,
    "exploration_final_eps": 0.01,
    "learning_starts": 0,
}
#: The paper's source budget: the policy "obtained by D3QL-TL after 1.5e5 iterations".
PAPER_SOURCE_BUDGET = 150_000
#: The paper's target budget (Fig. 9: 5e4 iterations).
PAPER_TARGET_BUDGET = 50_000
#: Radius (metres) around the station of the transferred experiences. The paper says "near the
#: station" without a number; 20 m covers the first/last 20 m of each loop.
DEFAULT_RADIUS = 20.0
ZOO_ENV_ID = "UAVDataCollection-v0"


@dataclass(frozen=True)
class Variant:
    """One learner of a scenario: transfer ``mode`` (``None``: none) and experience count."""

    mode: str | None = None
    n_experiences: int | None = None

    @property
    def name(self) -> str:
        """``"no transfer"``, ``"PT"``, ``"ET-<n>"`` or ``"hybrid-<n>"``."""
        if self.mode is None:
            return "no transfer"
        if self.mode == "policy":
            return "PT"
        return f"{'ET' if self.mode == 'experience' else 'hybrid'}-{self.n_experiences}"

    def scaled(self, factor: float) -> Variant:
        """The same variant with ``factor`` times the experiences (at least 1)."""
        if self.n_experiences is None:
            return self
        return Variant(self.mode, max(1, round(self.n_experiences * factor)))


#: scenario -> (target MDP, variants). The paper's Fig. 9 (a) and (b).
SCENARIOS: dict[int, tuple[str, tuple[Variant, ...]]] = {
    1: (
        "M_T1",
        (
            Variant(),
            *(Variant("experience", n) for n in (50, 100, 1000)),
            Variant("policy"),
            *(Variant("hybrid", n) for n in (50, 100, 1000)),
        ),
    ),
    2: (
        "M_T2",
        (Variant(), Variant("experience", 1000), Variant("policy"), Variant("hybrid", 1000)),
    ),
}
#: ``--quick`` transfers a tenth of the paper's experience counts (its source learns briefly).
QUICK_EXPERIENCE_SCALE = 0.1


def d3ql_hyperparameters(overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """D3QL keyword arguments: zoo entry (or the paper's values), then ``overrides``."""
    params = dict(PAPER_HYPERPARAMETERS)
    from sb3_d3ql.zoo import config_dir

    path = config_dir() / "d3ql.yml"
    if path.is_file():
        import yaml

        entry = (yaml.safe_load(path.read_text()) or {}).get(ZOO_ENV_ID) or {}
        if entry.get("semi_mdp"):
            # The shipped entry trains through envs.wrappers.DecisionWrapper (semi-MDP
            # decisions); these scenarios train per-slot D3QL, so its values do not apply.
            entry = {}
        import inspect

        from sb3_d3ql import D3QL

        accepted = set(inspect.signature(D3QL.__init__).parameters) - {"self", "policy", "env"}
        # rl-zoo3-only keys (n_timesteps, env_wrapper, callback, ...) are not D3QL arguments.
        entry = {k: v for k, v in entry.items() if k in accepted}
        if isinstance(entry.get("policy_kwargs"), str):
            import torch

            entry["policy_kwargs"] = eval(entry["policy_kwargs"], {"nn": torch.nn, "dict": dict})
        for key, value in list(entry.items()):
            if isinstance(value, str) and value.startswith("lin_"):
                from rl_zoo3.utils import linear_schedule

                entry[key] = linear_schedule(float(value[4:]))
        params.update(entry)
    params.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return params


def d3ql_tl_callback(
    sources: Sequence[ExperienceSource],
    config: UAVConfig,
    radius: float = DEFAULT_RADIUS,
    n_experiences: int | None = None,
    seed: int | None = 0,
) -> TransferCallback:
    """The paper's main D3QL-TL: experience transfer of the experiences gathered within
    ``radius`` metres of the station by the learners in ``sources`` (e.g. the D3QL and the
    Q-learning that learned ``M_S``; any format ``load_experiences`` reads)."""
    return TransferCallback(
        mode="experience",
        experiences=list(sources),
        n_experiences=n_experiences,
        selector=NearStationSelector.from_config(config, radius),
        seed=seed,
    )


def _train_env(config: UAVConfig, seed: int) -> gym.Env:
    env = gym.wrappers.TimeLimit(envs.UAVDataCollectionEnv(config), envs.MAX_EPISODE_STEPS)
    env.reset(seed=seed)
    return env


def _make_d3ql(config: UAVConfig, seed: int, params: dict[str, Any]):
    from sb3_d3ql import D3QL

    return D3QL("MlpPolicy", _train_env(config, seed), seed=seed, **params)


@dataclass(frozen=True)
class Settings:
    """Everything one scenario run depends on."""

    scenario: int
    budget: int
    source_budget: int
    seeds: tuple[int, ...]
    eval_freq: int
    eval_slots: int
    radius: float
    params: dict[str, Any]
    out: str
    experience_scale: float = 1.0

    @property
    def variants(self) -> tuple[Variant, ...]:
        """The scenario's variants, experience counts scaled by ``experience_scale``."""
        return tuple(v.scaled(self.experience_scale) for v in SCENARIOS[self.scenario][1])


def _source_paths(settings: Settings, seed: int) -> tuple[pathlib.Path, pathlib.Path]:
    out = pathlib.Path(settings.out)
    return out / f"source_seed{seed}.zip", out / f"source_seed{seed}_experiences.npz"


def _source_key(settings: Settings, seed: int) -> str:
    return json.dumps(
        {
            "budget": settings.source_budget,
            "seed": seed,
            "radius": settings.radius,
            "params": {k: repr(v) for k, v in sorted(settings.params.items())},
        },
        sort_keys=True,
    )


def train_source(settings: Settings, seed: int) -> tuple[pathlib.Path, pathlib.Path]:
    """Train (or reuse) the source D3QL on ``M_S``; save it and its near-station experiences."""
    model_path, exp_path = _source_paths(settings, seed)
    key_path = model_path.with_suffix(".json")
    key = _source_key(settings, seed)
    cached = model_path.is_file() and exp_path.is_file() and key_path.is_file()
    if cached and key_path.read_text() == key:
        return model_path, exp_path
    _limit_threads()
    source_config = UAVConfig.source()
    model = _make_d3ql(source_config, seed, settings.params)
    model.learn(settings.source_budget)
    saved = io.BytesIO()
    model.save(saved)
    atomic_write_bytes(model_path, saved.getvalue())
    export_experiences(
        model, exp_path, selector=NearStationSelector.from_config(source_config, settings.radius)
    )
    result = evaluate(model, source_config, n_slots=settings.eval_slots, seed=seed + 10_000)
    atomic_write_bytes(
        model_path.with_name(f"{model_path.stem}_eval.json"),
        json.dumps(result.as_dict(), indent=2).encode(),
    )
    atomic_write_bytes(key_path, key.encode())
    return model_path, exp_path


def _limit_threads() -> None:
    import torch

    torch.set_num_threads(1)


def run_variant(settings: Settings, variant: Variant, seed: int) -> dict[str, Any]:
    """Train one target learner; returns its curve rows and wall time."""
    _limit_threads()
    target_name = SCENARIOS[settings.scenario][0]
    config = UAVConfig.scenario(target_name)
    model = _make_d3ql(config, seed, settings.params)
    callbacks = []
    if variant.mode is not None:
        model_path, exp_path = _source_paths(settings, seed)
        callbacks.append(
            TransferCallback(
                source=model_path if variant.mode != "experience" else None,
                mode=variant.mode,
                experiences=exp_path if variant.mode != "policy" else None,
                n_experiences=variant.n_experiences,
                seed=seed,
            )
        )
    curve = LearningCurveCallback(
        config, eval_freq=settings.eval_freq, n_slots=settings.eval_slots, seed=seed + 10_000
    )
    callbacks.append(curve)
    start = time.perf_counter()
    model.learn(settings.budget, callback=callbacks)
    rows = [
        {
            "variant": variant.name,
            "seed": seed,
            "timesteps": step,
            **{("eval_seed" if k == "seed" else k): v for k, v in result.as_dict().items()},
        }
        for step, result in zip(curve.steps, curve.results, strict=True)
    ]
    return {"rows": rows, "seconds": time.perf_counter() - start}


def metric_table(
    curves: dict[str, LearningCurve], threshold: float, window: int
) -> list[dict[str, Any]]:
    """TL metrics of each variant against ``"no transfer"`` (seed-mean curves)."""
    base = curves["no transfer"]
    table = []
    for name, curve in curves.items():
        js = jump_start(curve, base)
        ag = asymptotic_gain(curve, base, window=window)
        tt = time_to_threshold(curve, base, threshold)
        table.append(
            {
                "variant": name,
                "initial": js.transfer,
                "jump_start": js.absolute,
                "jump_start_%": js.percent,
                "final": ag.transfer,
                "asymptotic_gain": ag.absolute,
                "asymptotic_gain_%": ag.percent,
                "time_to_threshold": tt.transfer,
                "time_saved": tt.absolute,
                "time_saved_%": tt.percent,
            }
        )
    return table


def _fmt(value: float, digits: int = 3) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "n/a"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def markdown_table(table: list[dict[str, Any]], threshold: float, settings: Settings) -> str:
    """The metric table as Markdown, with the settings it was made with."""
    lines = [
        f"Scenario {settings.scenario} (target {SCENARIOS[settings.scenario][0]}): "
        f"budget {settings.budget} steps, source {settings.source_budget} steps, seeds "
        f"{list(settings.seeds)}, evaluation every {settings.eval_freq} steps on "
        f"{settings.eval_slots} slots; threshold {threshold:.4f} (average reward per slot).",
        "",
        "| variant | initial | jump-start | jump-start % | final | asymptotic gain | "
        "asymptotic gain % | steps to threshold | steps saved | steps saved % |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in table:
        tt = row["time_to_threshold"]
        lines.append(
            f"| {row['variant']} | {_fmt(row['initial'])} | {_fmt(row['jump_start'])} | "
            f"{_fmt(row['jump_start_%'], 0)} | {_fmt(row['final'])} | "
            f"{_fmt(row['asymptotic_gain'])} | {_fmt(row['asymptotic_gain_%'], 0)} | "
            f"{'never' if math.isinf(tt) else int(tt)} | {_fmt(row['time_saved'], 0)} | "
            f"{_fmt(row['time_saved_%'], 0)} |"
        )
    return "\n".join(lines) + "\n"


def _csv_text(rows: list[dict[str, Any]]) -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return out.getvalue()


def _plot(curves: dict[str, LearningCurve], path: pathlib.Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, curve in curves.items():
        style = "-" if name in ("no transfer", "PT") else "--"
        ax.plot(curve.steps, curve.values, style, label=name)
    ax.set_xlabel("training steps (slots) on the target")
    ax.set_ylabel("average reward per slot (greedy)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())


def run_scenario(
    settings: Settings, jobs: int = 1, threshold: float | None = None, window: int = 3
) -> dict[str, pathlib.Path]:
    """Run one scenario and write its curves, plot and metric table; returns the paths."""
    out = pathlib.Path(settings.out)
    out.mkdir(parents=True, exist_ok=True)
    target_name, variants = SCENARIOS[settings.scenario][0], settings.variants
    needs_source = any(v.mode is not None for v in variants)
    with ProcessPoolExecutor(max_workers=jobs) if jobs > 1 else _Inline() as pool:
        # Baselines need no source: they run while the source learns.
        base_futures = [pool.submit(run_variant, settings, variants[0], s) for s in settings.seeds]
        if needs_source:
            for f in [pool.submit(train_source, settings, s) for s in settings.seeds]:
                f.result()
        futures = base_futures + [
            pool.submit(run_variant, settings, v, s) for v in variants[1:] for s in settings.seeds
        ]
        results = [f.result() for f in futures]
    rows = [row for r in results for row in r["rows"]]
    curves = {}
    for variant in variants:
        per_seed = [
            LearningCurve(
                [r["timesteps"] for r in rows if r["variant"] == variant.name and r["seed"] == s],
                [
                    r["average_reward"]
                    for r in rows
                    if r["variant"] == variant.name and r["seed"] == s
                ],
            )
            for s in settings.seeds
        ]
        curves[variant.name] = LearningCurve.mean(per_seed)
    if threshold is None:
        config = UAVConfig.scenario(target_name)
        lowest = fixed_speed_policies(config)["lowest"]
        threshold = evaluate(
            lowest, config, n_slots=settings.eval_slots, seed=10_000
        ).average_reward
    table = metric_table(curves, threshold, window)
    prefix = out / f"scenario{settings.scenario}"
    paths = {
        "curves": prefix.with_name(prefix.name + "_curves.csv"),
        "plot": prefix.with_name(prefix.name + "_curves.png"),
        "metrics": prefix.with_name(prefix.name + "_metrics.md"),
        "settings": prefix.with_name(prefix.name + "_settings.json"),
    }
    atomic_write_bytes(paths["curves"], _csv_text(rows).encode())
    _plot(curves, paths["plot"], f"Scenario {settings.scenario}: target {target_name}")
    atomic_write_bytes(paths["metrics"], markdown_table(table, threshold, settings).encode())
    record = {
        **asdict(settings),
        "params": {k: repr(v) for k, v in settings.params.items()},
        "threshold": threshold,
        "window": window,
        "seconds": {
            f"{r['rows'][0]['variant']}/{r['rows'][0]['seed']}": r["seconds"] for r in results
        },
    }
    atomic_write_bytes(paths["settings"], json.dumps(record, indent=2).encode())
    return paths


class _Inline:
    """A stand-in for an executor that runs each call at once (``--jobs 1``)."""

    class _Done:
        def __init__(self, value: Any) -> None:
            self._value = value

        def result(self) -> Any:
            return self._value

    def submit(self, fn, *args):
        return self._Done(fn(*args))

    def __enter__(self) -> _Inline:
        return self

    def __exit__(self, *exc) -> None:
        return None


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text}")
    return value


def main(argv: list[str]) -> int:
    """``sb3-d3ql transfer --scenario 1|2 [--quick] [--budget N] [--seeds ...] [--out DIR]``."""
    parser = argparse.ArgumentParser(
        prog="sb3-d3ql transfer", description="The paper's transfer-learning scenarios."
    )
    parser.add_argument("--scenario", type=int, choices=sorted(SCENARIOS), required=True)
    parser.add_argument(
        "--quick",
        action="store_true",
        help="tiny budgets (a smoke run for tests), unless given explicitly",
    )
    parser.add_argument("--budget", type=_positive_int, help="target training steps")
    parser.add_argument("--source-budget", type=_positive_int, help="source training steps")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--out", default="results/transfer")
    parser.add_argument("--eval-freq", type=_positive_int, help="steps between evaluations")
    parser.add_argument("--eval-slots", type=_positive_int, help="slots per evaluation")
    parser.add_argument(
        "--radius",
        type=float,
        help="metres around the station of the transferred experiences "
        f"(default {DEFAULT_RADIUS:g}; 100 with --quick)",
    )
    parser.add_argument(
        "--threshold", type=float, help="time-to-threshold level (default: lowest-speed baseline)"
    )
    parser.add_argument(
        "--window",
        type=_positive_int,
        default=3,
        help="evaluations averaged for the asymptotic performance",
    )
    parser.add_argument("--jobs", type=_positive_int, default=1, help="worker processes")
    for name, kind in (
        ("gamma", float),
        ("learning-rate", float),
        ("target-update-interval", int),
        ("exploration-fraction", float),
        ("exploration-final-eps", float),
        ("learning-starts", int),
        ("buffer-size", int),
        ("batch-size", int),
        ("train-freq", int),
    ):
        parser.add_argument(f"--{name}", type=kind, help=f"D3QL {name.replace('-', '_')}")
    args = parser.parse_args(argv)
    quick = args.quick
    overrides = {
        k: getattr(args, k)
        for k in (
            "gamma",
            "learning_rate",
            "target_update_interval",
            "exploration_fraction",
            "exploration_final_eps",
            "learning_starts",
            "buffer_size",
            "batch_size",
            "train_freq",
        )
    }
    if quick:
        overrides = {
            "target_update_interval": 100,
            "buffer_size": 5_000,
            **{k: v for k, v in overrides.items() if v is not None},
        }
    budget = args.budget or (300 if quick else PAPER_TARGET_BUDGET)
    settings = Settings(
        scenario=args.scenario,
        budget=budget,
        source_budget=args.source_budget or (2_000 if quick else PAPER_SOURCE_BUDGET),
        seeds=tuple(args.seeds),
        eval_freq=args.eval_freq or max(1, budget // (3 if quick else 25)),
        eval_slots=args.eval_slots or (200 if quick else 5_000),
        radius=args.radius or (100.0 if quick else DEFAULT_RADIUS),
        params=d3ql_hyperparameters(overrides),
        out=args.out,
        experience_scale=QUICK_EXPERIENCE_SCALE if quick else 1.0,
    )
    paths = run_scenario(settings, jobs=args.jobs, threshold=args.threshold, window=args.window)
    print(pathlib.Path(paths["metrics"]).read_text())
    for kind, path in paths.items():
        print(f"{kind}: {path}")
    return 0
