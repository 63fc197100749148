"""One runner: (algorithm, env id, zoo entry + overrides, seed, slot budget) -> a scored record.

A :class:`ZooRun` trains through ``sb3-d3ql train`` in this process (rl-zoo3's own
``ExperimentManager``: the entry of ``zoo_configs/<algo>.yml`` with rl-zoo3's preprocessing,
its env construction, wrappers, callbacks and saving), then scores the saved model per slot with
:func:`envs.evaluate` from ``s = 0, e = E``. Overrides may hold Python objects (a
``TransferCallback``), so no generated config files are needed; a model trained on decisions
replays them in its ``predict``, so nothing is read back from the run folder to know how it acts.

:func:`run_many` runs several in child processes (one torch thread each, a fresh process per
run, so each record's ``peak_memory_mib`` is that run's) and returns the records in order.
A run whose model exists is not trained again (its record is recomputed from the saved model).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os
import resource
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_d3ql.common.files import atomic_write_text


def algorithms() -> dict[str, Any]:
    """The algorithms this project has zoo configs for (``zoo_configs/<algo>.yml``), each with
    its class from rl-zoo3's algorithm table (``rl_zoo3.utils.ALGOS``)."""
    from rl_zoo3.utils import ALGOS

    from sb3_d3ql import zoo

    zoo.register()
    return {
        p.stem: ALGOS[p.stem] for p in sorted(zoo.config_dir().glob("*.yml")) if p.stem in ALGOS
    }


@dataclass(frozen=True)
class ZooRun:
    """One training run and its score.

    :param algo: zoo algorithm name with a config here (see :func:`algorithms`).
    :param env_id: registered env id of the zoo entry (``UAVDataCollection-v0``, ...).
    :param seed: training seed (the score's evaluation uses ``eval_seed``).
    :param folder: this run's log folder (``-f``); one folder per run.
    :param hyperparams: overrides of the zoo entry (rl-zoo3 ``-params`` semantics; values may
        be Python objects).
    :param max_slots: training budget in slots (``StopTrainingOnSlotBudget``); ``None`` keeps
        the entry's.
    :param n_timesteps: model steps (``-n``); ``None`` keeps the entry's.
    :param eval_freq: model steps between the zoo's evaluations (``-1``: none).
    :param eval_slots: slots of the final score (0: no score).
    :param eval_seed: seed of the final score's packet arrivals (default ``1000 + seed``).
    :param save_replay_buffer: keep the replay buffer (a transfer source).
    :param progress: show the slot progress bar.
    """

    algo: str
    env_id: str
    seed: int
    folder: Path
    hyperparams: dict[str, Any] = field(default_factory=dict)
    max_slots: int | None = None
    n_timesteps: int | None = None
    eval_freq: int = -1
    eval_slots: int = 50_000
    eval_seed: int | None = None
    save_replay_buffer: bool = False
    progress: bool = True

    def __post_init__(self) -> None:
        if self.algo not in algorithms():
            raise ValueError(f"algo must be one of {sorted(algorithms())}, got {self.algo!r}")
        for name in ("max_slots", "n_timesteps"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, (int, np.integer)) or value < 1):
                raise ValueError(f"{name} must be None or an integer >= 1, got {value!r}")
        if not isinstance(self.eval_slots, (int, np.integer)) or self.eval_slots < 0:
            raise ValueError(f"eval_slots must be an integer >= 0, got {self.eval_slots!r}")

    @property
    def run_folder(self) -> Path:
        """The zoo's folder of this run (``<folder>/<algo>/<env_id>_1``)."""
        return Path(self.folder) / self.algo / f"{self.env_id}_1"

    @property
    def model_path(self) -> Path:
        return self.run_folder / f"{self.env_id}.zip"

    def argv(self) -> list[str]:
        """The ``sb3-d3ql train`` command line of this run."""
        argv = ["--algo", self.algo, "--env", self.env_id, "--seed", str(self.seed)]
        argv += ["-f", str(self.folder), "--eval-freq", str(self.eval_freq)]
        argv += ["--num-threads", "1", "--verbose", "0"]
        if self.n_timesteps is not None:
            argv += ["-n", str(self.n_timesteps)]
        if self.max_slots is not None:
            argv += ["--max-slots", str(self.max_slots)]
        if self.save_replay_buffer:
            argv += ["--save-replay-buffer"]
        if not self.progress:
            argv += ["--no-progress"]
        return argv


def load_model(algo: str, path: Path) -> Any:
    """The saved model of a zoo run of ``algo``."""
    return algorithms()[algo].load(path, device="cpu")


def train(run: ZooRun) -> Path:
    """Train ``run`` unless its model exists; return the model's path.

    The training's wall time (seconds) is kept beside the model (:func:`train_seconds`).
    """
    from sb3_d3ql.zoo.train import main as train_main

    if not run.model_path.is_file():
        if run.run_folder.exists():
            # An interrupted try: the zoo would number a new folder; start this one afresh.
            import shutil

            shutil.rmtree(run.run_folder)
        started = time.perf_counter()
        train_main(run.argv(), hyperparams=run.hyperparams or None)
        if run.model_path.is_file():
            seconds = time.perf_counter() - started
            atomic_write_text(_seconds_path(run), f"{seconds!r}\n")
    if not run.model_path.is_file():
        raise FileNotFoundError(f"training {run.algo} on {run.env_id} saved no {run.model_path}")
    return run.model_path


def _seconds_path(run: ZooRun) -> Path:
    return run.run_folder / "train_seconds.txt"


def train_seconds(run: ZooRun) -> float:
    """The wall time (seconds) of the training that saved ``run``'s model; ``nan`` if that was
    not recorded (a model trained elsewhere, or none yet)."""
    try:
        return float(_seconds_path(run).read_text())
    except (FileNotFoundError, ValueError):
        return float("nan")


def training_slots(run_folder: Path) -> int:
    """Slots the training envs ran (from the zoo's ``monitor.csv`` files: slots per episode)."""
    import csv

    slots = 0
    for monitor in run_folder.glob("*.monitor.csv"):
        with open(monitor) as f:
            rows = csv.DictReader(line for line in f if not line.startswith("#"))
            slots += sum(int(row["l"]) for row in rows)
    return slots


def execute(run: ZooRun) -> dict[str, Any]:
    """Train (if needed) and score ``run``: a flat record (JSON-serialisable).

    Keys: the run's identity (``algo``, ``env_id``, ``seed``), ``average_reward``,
    ``throughput``, ``energy_per_slot``, ``voluntary_returns``, ``forced_returns`` of the final
    model over ``eval_slots`` slots, ``model_steps``, ``train_seconds`` (wall time of the
    training that saved the model, :func:`train_seconds`), ``peak_memory_mib`` (this
    process's).
    """
    import envs

    model = load_model(run.algo, train(run))
    record: dict[str, Any] = {
        "algo": run.algo,
        "env_id": run.env_id,
        "seed": run.seed,
        "model_steps": int(model.num_timesteps),
        "train_seconds": train_seconds(run),
    }
    if run.eval_slots:
        config = envs.UAVConfig.scenario(envs.ENV_IDS[run.env_id])
        seed = 1000 + run.seed if run.eval_seed is None else run.eval_seed
        result = envs.evaluate(model, config, n_slots=run.eval_slots, seed=seed)
        record.update(
            {k: v for k, v in result.as_dict().items() if k not in ("n_envs", "seed", "n_slots")}
        )
    record["peak_memory_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return record


def _child(run: ZooRun) -> dict[str, Any]:
    import torch

    torch.set_num_threads(1)
    with open(os.devnull, "w") as quiet, contextlib.redirect_stdout(quiet):
        return execute(run)


def run_many(runs: Sequence[ZooRun], jobs: int = 1) -> list[dict[str, Any]]:
    """:func:`execute` each run in a fresh child process, ``jobs`` at a time, in order."""
    if not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be an integer >= 1, got {jobs!r}")
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(
        max_workers=jobs, mp_context=context, max_tasks_per_child=1
    ) as pool:
        return list(pool.map(_child, runs))
