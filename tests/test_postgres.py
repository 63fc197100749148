"""Distributed tuning: two ``sb3-d3ql train -optimize`` workers share one PostgreSQL study.

Needs a server: ``SB3_D3QL_POSTGRES_URL`` (``.ci/services`` starts one and exports it), e.g.
``postgresql+psycopg2://user:password@127.0.0.1:5432/db``. Skipped when unset.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import uuid

import optuna
import pytest
import yaml
from optuna.trial import TrialState

URL = os.environ.get("SB3_D3QL_POSTGRES_URL")
pytestmark = pytest.mark.skipif(not URL, reason="SB3_D3QL_POSTGRES_URL is not set")

N_TRIALS = 3  # per worker


def test_two_workers_share_one_study(tmp_path):
    conf = tmp_path / "tiny_d3ql.yml"  # independent of zoo_configs/d3ql.yml
    conf.write_text(
        yaml.safe_dump(
            {
                "UAVDataCollection-v0": {
                    "env_wrapper": "sb3_d3ql.zoo.PerSlotEpisodeStatistics",
                    "n_timesteps": 200,
                    "policy": "MlpPolicy",
                }
            }
        )
    )
    name = f"test_two_workers_{uuid.uuid4().hex[:12]}"
    command = [
        sys.executable, "-m", "sb3_d3ql.zoo.train",
        "--algo", "d3ql", "--env", "UAVDataCollection-v0", "-optimize", "--conf-file", str(conf),
        "--storage", URL, "--study-name", name, "--n-trials", str(N_TRIALS),
        "-n", "200", "--n-evaluations", "1", "--eval-episodes", "1",
        "--eval-env-kwargs", "max_episode_steps:200",
        "--sampler", "random", "--pruner", "none", "--no-optim-plots", "--num-threads", "1",
    ]  # fmt: skip
    # Same command, different seeds (the same seed would draw the same random params)
    workers = [
        subprocess.Popen(
            [*command, "--seed", str(seed)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
        )
        for seed in (1, 2)
    ]
    try:
        for worker in workers:
            _, stderr = worker.communicate(timeout=180)
            assert worker.returncode == 0, stderr[-3000:]
        trials = optuna.load_study(study_name=name, storage=URL).trials
        # Every trial of both workers, each number once, none lost or left running
        assert sorted(t.number for t in trials) == list(range(2 * N_TRIALS))
        assert all(t.state == TrialState.COMPLETE for t in trials)
        by_worker: dict[str, int] = {}
        for trial in trials:
            by_worker[trial.user_attrs["worker"]] = by_worker.get(trial.user_attrs["worker"], 0) + 1
        pids = sorted(int(worker_name.rsplit(":", 1)[1]) for worker_name in by_worker)
        assert pids == sorted(w.pid for w in workers)
        assert set(by_worker.values()) == {N_TRIALS}
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
        with contextlib.suppress(KeyError):  # the study was never created
            optuna.delete_study(study_name=name, storage=URL)
