"""Optuna via ``sb3-d3ql train -optimize``: default SQLite storage, resume, heartbeat, retry."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import yaml
from optuna.trial import TrialState

from sb3_d3ql.zoo import tuning

#: A tiny trial: 200 training steps, one evaluation of one 200-slot episode, no pruning.
TINY_TRIAL = (
    "--algo", "d3ql", "--env", "UAVDataCollection-v0", "-optimize",
    "-n", "200", "--n-evaluations", "1", "--eval-episodes", "1",
    "--eval-env-kwargs", "max_episode_steps:200",
    "--sampler", "random", "--pruner", "none", "--no-optim-plots", "--num-threads", "1",
)  # fmt: skip


#: The per-slot D3QL entry the tuning tests start from (independent of zoo_configs/d3ql.yml).
CONF = {
    "UAVDataCollection-v0": {
        "env_wrapper": "sb3_d3ql.zoo.PerSlotEpisodeStatistics",
        "n_timesteps": 200,
        "policy": "MlpPolicy",
    }
}


def train(*args: str, cwd, **kwargs) -> subprocess.Popen:
    conf = Path(cwd) / "tiny_d3ql.yml"
    conf.write_text(yaml.safe_dump(CONF))
    return subprocess.Popen(
        [sys.executable, "-m", "sb3_d3ql.zoo.train", "--conf-file", str(conf), *args],
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def finish(proc: subprocess.Popen, timeout: float = 120) -> None:
    _, stderr = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, stderr[-3000:]


def load(storage: str, name: str) -> optuna.Study:
    return optuna.load_study(study_name=name, storage=storage)


@pytest.mark.slow
def test_default_sqlite_storage_persists_and_resumes(tmp_path):
    """No --storage: the study lives in logs/d3ql/optuna.db; a rerun continues the same study."""
    finish(train(*TINY_TRIAL, "--n-trials", "3", "--seed", "1", cwd=tmp_path))
    storage = f"sqlite:///{tmp_path / 'logs' / 'd3ql' / 'optuna.db'}"
    name = tuning.default_study_name("d3ql", "UAVDataCollection-v0")
    first = load(storage, name).trials
    assert [t.number for t in first] == [0, 1, 2]
    assert all(t.state == TrialState.COMPLETE for t in first)

    # Resume: --max-total-trials counts the trials already in the study
    finish(train(*TINY_TRIAL, "--max-total-trials", "5", "--seed", "2", cwd=tmp_path))
    trials = load(storage, name).trials
    assert [t.number for t in trials] == [0, 1, 2, 3, 4]
    assert all(t.state == TrialState.COMPLETE for t in trials)
    for before, after in zip(first, trials[:3], strict=True):
        assert after.params == before.params and after.value == before.value
    # Each trial's objective is a reward per slot, within the reward bounds of one slot
    assert all(-10.0 <= t.value <= 2.0 for t in trials)


@pytest.mark.slow
def test_killed_worker_trial_is_failed_and_retried(tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    common = (*TINY_TRIAL, "--storage", storage, "--study-name", "kill")
    heartbeat = ("--heartbeat-interval", "1", "--grace-period", "2")
    # Worker 1: a long trial, killed (SIGKILL: no cleanup at all) while it runs
    worker = train(*common, *heartbeat, "--n-trials", "1", "-n", "200000", cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        running: list = []
        while time.monotonic() < deadline and not running:
            time.sleep(0.5)
            assert worker.poll() is None, worker.stderr.read()[-3000:]
            with contextlib.suppress(KeyError):  # study not created yet
                running = load(storage, "kill").get_trials(states=(TrialState.RUNNING,))
        assert running, "worker 1 never started a trial"
        time.sleep(1.5)  # at least one heartbeat written
    finally:
        os.kill(worker.pid, signal.SIGKILL)
        worker.wait()
    killed = load(storage, "kill").trials
    assert [t.state for t in killed] == [TrialState.RUNNING]  # stale, nobody marked it yet
    time.sleep(2.5)  # past the grace period

    # Worker 2 marks the stale trial failed, re-runs its params, and the study is complete
    retry = train(*common, *heartbeat, "--n-trials", "1", cwd=tmp_path)
    finish(retry)
    trials = load(storage, "kill").trials
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.COMPLETE]
    assert trials[1].system_attrs["failed_trial"] == 0
    assert trials[1].params == killed[0].params
    assert trials[1].user_attrs["worker"].endswith(f":{retry.pid}")


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"heartbeat_interval": 0}, "heartbeat_interval"),
        ({"heartbeat_interval": 5, "grace_period": -1}, "grace_period"),
        ({"max_retry": -1}, "max_retry"),
    ],
)
def test_storage_rejects_bad_heartbeat_settings(tmp_path, kwargs, name):
    with pytest.raises(ValueError, match=name):
        tuning.make_storage(f"sqlite:///{tmp_path / 'x.db'}", **kwargs)
    assert not (tmp_path / "x.db").exists()


def test_heartbeat_storages_swaps_only_rdb_urls(tmp_path):
    url = f"sqlite:///{tmp_path / 'h.db'}"
    original = optuna.create_study
    with tuning.heartbeat_storages(heartbeat_interval=7, max_retry=1):
        with_heartbeat = optuna.create_study(storage=url, study_name="a")
        in_memory = optuna.create_study()
    assert optuna.create_study is original
    assert with_heartbeat._storage.get_heartbeat_interval() == 7
    assert not hasattr(in_memory._storage, "get_heartbeat_interval")
    # Outside the block, the same URL opens without heartbeat
    plain = optuna.create_study(storage=url, study_name="b")
    assert plain._storage.get_heartbeat_interval() is None
