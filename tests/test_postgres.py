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


@pytest.mark.slow
@pytest.mark.postgres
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


#: Slots of each grid point's evaluation: about 4 s, so that the worker killed while it runs
#: a point (the test polls every 0.05 s) is killed inside that point, not after it.
GRID_EVAL_SLOTS = 300_000

GRID_WORKER = f"""
import sys
from pathlib import Path
from sb3_d3ql.experiments import grid
from sb3_d3ql.experiments.runners import RunSpec
grid.HEARTBEAT_INTERVAL, grid.GRACE_PERIOD = 1, 4
specs = [RunSpec("t_b", name, 0, sweep="t_b", value=float(v), eval_slots={GRID_EVAL_SLOTS})
         for v in (5, 10, 15, 20) for name in ("lowest", "middle", "highest")]
grid.run_grid(specs, Path(sys.argv[1]), sys.argv[3], sys.argv[2], progress=False)
"""


def _grid_specs():
    from sb3_d3ql.experiments.runners import RunSpec

    return [
        RunSpec("t_b", name, 0, sweep="t_b", value=float(v), eval_slots=GRID_EVAL_SLOTS)
        for v in (5, 10, 15, 20)
        for name in ("lowest", "middle", "highest")
    ]


@pytest.mark.slow
@pytest.mark.postgres
def test_two_grid_workers_on_one_postgresql_grid_lose_and_repeat_nothing(tmp_path):
    """Two ``reproduce``-style grid workers on two machines (separate output folders) share
    one PostgreSQL study; one is killed in the middle of a run. The other finishes the grid,
    a rerun after the heartbeat grace period runs the killed point, and every point has
    exactly one result, recorded once."""
    import time

    from sb3_d3ql.experiments import grid

    experiment = f"test_grid_{uuid.uuid4().hex[:12]}"  # a study of its own
    specs = _grid_specs()
    name = grid.study_name(experiment, specs)
    outs = [tmp_path / "machine_a", tmp_path / "machine_b"]

    def worker(out):
        return [sys.executable, "-c", GRID_WORKER, str(out), URL, experiment]

    workers = [subprocess.Popen(worker(out), stderr=subprocess.PIPE, text=True) for out in outs]
    try:
        # Kill worker A once it has finished a point and both workers are running one.
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            done_a = list(outs[0].glob("runs/*.json"))
            try:
                study = optuna.load_study(study_name=name, storage=URL)
                running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
            except KeyError:
                running = []
            if done_a and len(running) == 2:
                break
            time.sleep(0.05)
        workers[0].kill()
        workers[0].wait()
        _, stderr = workers[1].communicate(timeout=300)
        assert workers[1].returncode == 0, stderr[-3000:]
        time.sleep(5)  # past the grace period: the killed worker's trial is stale
        rerun = subprocess.run(worker(outs[1]), capture_output=True, text=True, timeout=300)
        assert rerun.returncode == 0, rerun.stderr[-3000:]
        # Every point: one result, from one complete trial, written by one machine.
        keys = sorted(s.key for s in specs)
        assert sorted(grid.collect(specs, outs[1], URL, experiment)) == keys
        study = optuna.load_study(study_name=name, storage=URL)
        complete = [t.user_attrs["run_key"] for t in study.trials if t.state == TrialState.COMPLETE]
        assert sorted(complete) == keys
        written = [p.name for out in outs for p in out.glob("runs/*.json")]
        assert len(written) == len(set(written)) == len(keys)
        assert any(t.state == TrialState.FAIL for t in study.trials)  # the killed run
    finally:
        for process in workers:
            if process.poll() is None:
                process.kill()
        with contextlib.suppress(KeyError):
            optuna.delete_study(study_name=name, storage=URL)


@pytest.mark.postgres
def test_the_readmes_bare_postgresql_url_works(tmp_path):
    """``--storage postgresql://user:pw@host/db`` as the README writes it (SQLAlchemy reads a
    bare URL as psycopg 3; the installed driver is psycopg2)."""
    bare = "postgresql://" + URL.split("://", 1)[1]
    conf = tmp_path / "tiny_d3ql.yml"
    conf.write_text(yaml.safe_dump({"UAVDataCollection-v0": {
        "env_wrapper": "sb3_d3ql.zoo.PerSlotEpisodeStatistics", "n_timesteps": 100,
        "policy": "MlpPolicy"}}))  # fmt: skip
    name = f"test_bare_url_{uuid.uuid4().hex[:12]}"
    command = [
        sys.executable, "-m", "sb3_d3ql.zoo.train", "--algo", "d3ql", "--env",
        "UAVDataCollection-v0", "-optimize", "--conf-file", str(conf), "--storage", bare,
        "--study-name", name, "--n-trials", "1", "-n", "100", "--n-evaluations", "1",
        "--eval-episodes", "1", "--no-optim-plots", "--num-threads", "1",
    ]  # fmt: skip
    try:
        done = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path, timeout=180)
        assert done.returncode == 0, done.stderr[-3000:]
        trials = optuna.load_study(study_name=name, storage=URL).trials
        assert [t.state for t in trials] == [TrialState.COMPLETE]
    finally:
        with contextlib.suppress(KeyError):
            optuna.delete_study(study_name=name, storage=URL)
