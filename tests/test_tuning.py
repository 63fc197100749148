"""Optuna via ``sb3-d3ql train -optimize``: default SQLite storage, resume, heartbeat, retry;
the callback parameters of the UAV entries; ``benchmarks/tune.py``'s search space and objective."""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import inspect
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import optuna
import pytest
import rl_zoo3.exp_manager
import yaml
from optuna.trial import TrialState

from sb3_d3ql import D3QL, zoo
from sb3_d3ql.common.callbacks import GradientStepsPerSlot
from sb3_d3ql.common.reward_rate import GreedyRewardRate
from sb3_d3ql.experiments.presets import setting_config
from sb3_d3ql.zoo import tuning
from sb3_d3ql.zoo.train import ExperimentManager

ROOT = Path(__file__).resolve().parents[1]
UAV = "UAVDataCollection-v0"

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
    name = tuning.default_study_name("d3ql", "UAVDataCollection-v0", n_timesteps=200)
    assert name == "d3ql_UAVDataCollection-v0_n200"  # TINY_TRIAL's -n 200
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


# ---------------------------------------------------------------------- callback parameters
#: A small D3QL trial of :func:`tuning.sample_d3ql_params` (buffer, batch and network small).
SMALL_TRIAL = {
    "one_minus_gamma": 0.01, "learning_rate": 1e-3, "batch_size_pow": 4, "buffer_size": 10_000,
    "learning_starts": 0, "exploration_fraction": 0.1, "exploration_final_eps": 0.05,
    "target_update_interval": 10, "train_freq": 1, "n_steps": 1, "net_arch": "small",
    "dueling_aggregation": "mean", "double_q": True,
}  # fmt: skip
#: The callback parameters of a UAV trial.
UAV_CALLBACK_PARAMS = {"gradient_steps_per_slot": 0.61, "reward_rate_horizon": 3_000}


def _optimizing(tmp_path, env_id: str, **kwargs) -> ExperimentManager:
    """The manager of ``-optimize`` on the shipped entry of ``env_id``, set up for trials of 10
    model steps, evaluated once over one 50-step episode."""
    zoo.register()
    manager = ExperimentManager(
        None, "d3ql", env_id, str(tmp_path), config=str(zoo.default_config("d3ql", env_id)),
        optimize_hyperparameters=True, n_timesteps=10, n_evaluations=1, n_eval_episodes=1,
        eval_env_kwargs={"max_episode_steps": 50}, progress=False, verbose=0, **kwargs,
    )  # fmt: skip
    assert manager.setup_experiment() is None
    return manager


@pytest.fixture
def built_callbacks(monkeypatch) -> list[list]:
    """Every callback list rl-zoo3's manager builds (the last: the latest trial's)."""
    built: list[list] = []
    real = rl_zoo3.exp_manager.get_callback_list

    def spy(hyperparams):
        built.append(real(hyperparams))
        return built[-1]

    monkeypatch.setattr(rl_zoo3.exp_manager, "get_callback_list", spy)
    return built


def test_a_uav_trial_samples_the_per_slot_rate_and_its_callbacks_get_it(tmp_path, built_callbacks):
    manager = _optimizing(tmp_path, UAV, max_slots=20)  # (10 decisions are >= 30 slots)
    entry_spec = manager.specified_callbacks
    # A FixedTrial refuses a parameter it was not given: sampling gradient_steps would fail.
    trial = optuna.trial.FixedTrial({**SMALL_TRIAL, **UAV_CALLBACK_PARAMS})
    manager.objective(trial)
    assert set(UAV_CALLBACK_PARAMS) <= set(trial.params)
    assert "gradient_steps" not in trial.params
    (per_slot,) = [c for c in built_callbacks[-1] if isinstance(c, GradientStepsPerSlot)]
    (rate,) = [c for c in built_callbacks[-1] if isinstance(c, GreedyRewardRate)]
    assert per_slot.per_slot == 0.61 and rate.rate.horizon == 3_000
    # The entry's spec is the manager's again (the next trial starts from it).
    assert manager.specified_callbacks is entry_spec
    assert {"sb3_d3ql.common.callbacks.GradientStepsPerSlot": {"per_slot": 0.27}} in entry_spec


def test_a_trial_with_a_slot_budget_is_evaluated_on_the_budgets_schedule(tmp_path):
    """The entry's slot budget ends training long before n_timesteps / n_evaluations model
    steps, where the zoo would evaluate: the evaluations come every max_slots / K slots."""
    zoo.register()
    manager = ExperimentManager(
        None, "d3ql", UAV, str(tmp_path), config=str(zoo.default_config("d3ql", UAV)),
        optimize_hyperparameters=True, n_timesteps=100_000, n_evaluations=3, n_eval_episodes=1,
        eval_env_kwargs={"max_episode_steps": 50}, max_slots=600, progress=False, verbose=0,
    )  # fmt: skip
    assert manager.setup_experiment() is None
    study = optuna.create_study(direction="maximize")
    study.enqueue_trial({**SMALL_TRIAL, **UAV_CALLBACK_PARAMS})
    study.optimize(manager.objective, n_trials=1)
    (trial,) = study.trials
    assert trial.state == TrialState.COMPLETE
    assert sorted(trial.intermediate_values) == [1, 2, 3]
    assert -10.0 <= trial.value <= 2.0  # a reward per slot, not the zoo's initial -inf


def test_a_cartpole_trial_still_samples_gradient_steps(tmp_path, built_callbacks):
    manager = _optimizing(tmp_path, "CartPole-v1")
    trial = optuna.trial.FixedTrial({**SMALL_TRIAL, "gradient_steps": 3})
    manager.objective(trial)
    assert trial.params["gradient_steps"] == 3
    assert not set(tuning.CALLBACK_PARAMS) & set(trial.params)
    assert not any(isinstance(c, GradientStepsPerSlot) for c in built_callbacks[-1])


def test_trials_in_threads_each_get_their_own_callbacks(tmp_path, monkeypatch):
    """rl-zoo3's --n-jobs runs trials in threads of one manager: no trial sees another's."""
    manager = ExperimentManager(None, "d3ql", UAV, str(tmp_path), config=str(zoo.default_config(
        "d3ql", UAV)), optimize_hyperparameters=True, progress=False)  # fmt: skip
    manager.specified_callbacks = zoo.entry_callbacks(zoo.entry("d3ql", UAV))
    both_started = threading.Barrier(2, timeout=10)
    seen: dict[float, float] = {}

    def zoo_objective(self, trial):
        both_started.wait()  # each thread has set its trial's callbacks
        (item,) = [c for c in self.specified_callbacks if "GradientStepsPerSlot" in str(c)]
        seen[trial.params["gradient_steps_per_slot"]] = next(iter(item.values()))["per_slot"]
        return 0.0

    monkeypatch.setattr(rl_zoo3.exp_manager.ExperimentManager, "objective", zoo_objective)
    trials = [
        optuna.trial.FixedTrial({"gradient_steps_per_slot": rate, "reward_rate_horizon": 5_000})
        for rate in (0.1, 0.9)
    ]
    threads = [threading.Thread(target=manager.objective, args=(t,)) for t in trials]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert seen == {0.1: 0.1, 0.9: 0.9}


def test_the_params_of_a_uav_trial_are_an_entry_override(tmp_path):
    """The zoo's report (``trial.params``) through ``--trial-id``'s converter, or ``-params``:
    the callback parameters reach the callbacks, and the dead gradient_steps is not set."""
    params = {**SMALL_TRIAL, **UAV_CALLBACK_PARAMS}
    override = tuning.convert_d3ql_params(params)
    assert "gradient_steps" not in override
    manager = ExperimentManager(None, "d3ql", UAV, str(tmp_path), config=str(zoo.default_config(
        "d3ql", UAV)), hyperparams=override, progress=False)  # fmt: skip
    hyperparams, saved = manager.read_hyperparameters()
    assert not set(tuning.CALLBACK_PARAMS) & (set(hyperparams) | set(saved))
    assert {"sb3_d3ql.common.callbacks.GradientStepsPerSlot": {"per_slot": 0.61}} in saved[
        "callback"
    ]
    _, _, callbacks, _ = manager._preprocess_hyperparams(hyperparams)
    (per_slot,) = [c for c in callbacks if isinstance(c, GradientStepsPerSlot)]
    (rate,) = [c for c in callbacks if isinstance(c, GreedyRewardRate)]
    assert per_slot.per_slot == 0.61 and rate.rate.horizon == 3_000


@pytest.mark.parametrize(
    ("callbacks", "params", "message"),
    [
        ([], {"gradient_steps_per_slot": 0.5}, "has none"),
        (["x.GradientStepsPerSlot"], {"gradient_steps_per_slot": 0}, "must be a number > 0"),
        (["x.GradientStepsPerSlot"], {"gradient_steps_per_slot": "a"}, "must be a number > 0"),
        (["x.GradientStepsPerSlot"], {"gradient_step_per_slot": 0.5}, "is not one of"),
    ],
)
def test_callback_params_refuse_bad_input(callbacks, params, message):
    with pytest.raises(ValueError, match=message):
        tuning.set_callback_params(callbacks, params)


def test_set_callback_params_keeps_the_other_items_and_arguments():
    budget = {"x.StopTrainingOnSlotBudget": {"max_slots": 10}}
    given = ["x.GradientStepsPerSlot", budget, {"x.GreedyRewardRate": {"horizon": 1, "initial": 2}}]
    out = tuning.set_callback_params(given, {"gradient_steps_per_slot": 0.5,
                                             "reward_rate_horizon": 30})  # fmt: skip
    assert out == [{"x.GradientStepsPerSlot": {"per_slot": 0.5}}, budget,
                   {"x.GreedyRewardRate": {"horizon": 30, "initial": 2}}]  # fmt: skip
    assert out[1] is budget and given[0] == "x.GradientStepsPerSlot"


# ---------------------------------------------------------------------- benchmarks/tune.py
@pytest.fixture(scope="module")
def tune():
    spec = importlib.util.spec_from_file_location("tune", ROOT / "benchmarks" / "tune.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _args(settings=("M_S",), seeds=(0, 1), objective="mean", **kwargs) -> argparse.Namespace:
    """tune.py's arguments of a study (300 training slots, 100-slot scores)."""
    values = {"settings": list(settings), "seeds": list(seeds), "objective": objective,
              "max_slots": 300, "eval_slots": 100, "study_name": "t",
              "max_gradient_samples_per_slot": 1e6, **kwargs}  # fmt: skip
    return argparse.Namespace(**values)


def test_tune_starts_from_the_shipped_entry_and_samples_around_it(tune):
    entry = zoo.entry("d3ql", UAV)
    first = tune.entry_setting()
    assert first == {
        **{k: entry[k] for k in tune.SPACE if k in entry},
        **tuning.callback_params(zoo.entry_callbacks(entry)),
    }
    assert set(first) == set(tune.SPACE) and first["gradient_steps_per_slot"] == 0.27
    trial = optuna.trial.FixedTrial(first)
    assert tune.sample(trial) == first and trial.params == first
    assert not {"reward_offset", "gradient_steps"} & set(first)
    # Every parameter is a D3QL hyperparameter or a callback parameter the zoo's manager takes.
    d3ql = set(inspect.signature(D3QL.__init__).parameters)
    assert set(tune.SPACE) - set(tuning.CALLBACK_PARAMS) <= d3ql


def test_tune_reads_its_first_trial_from_the_entry(tune, monkeypatch):
    entry = zoo.entry("d3ql", UAV)
    gps = "sb3_d3ql.common.callbacks.GradientStepsPerSlot"
    callbacks = [{gps: {"per_slot": 0.4}} if zoo.callback_name(c) == "GradientStepsPerSlot"
                 else c for c in zoo.entry_callbacks(entry)]  # fmt: skip
    changed = {**entry, "gamma": 0.995, "batch_size": 64, "callback": callbacks}
    monkeypatch.setattr(tune.zoo, "entry", lambda algo, env_id: changed)
    first = tune.entry_setting()
    assert first["gamma"] == 0.995 and first["batch_size"] == 64
    assert first["gradient_steps_per_slot"] == 0.4
    monkeypatch.setattr(tune.zoo, "entry", lambda algo, env_id: {**changed, "gamma": 0.9})
    with pytest.raises(ValueError, match=r"gamma 0\.9 is outside the search space"):
        tune.entry_setting()


def test_tune_objective_is_the_mean_or_the_worst_setting_of_the_seed_means(tune):
    ratios = {"M_S": [0.9, 0.7], "t_b=40": [0.6], "M_T2": []}
    assert tune.objective_value(ratios, "mean") == pytest.approx(0.7)
    assert tune.objective_value(ratios, "worst") == pytest.approx(0.6)
    with pytest.raises(ValueError, match="objective must be one of"):
        tune.objective_value(ratios, "median")
    # Seed by seed, each seed over every setting; a report after each run.
    runs = tune.run_order(["M_S", "t_b=40"], [0, 1])
    assert runs == [("M_S", 0), ("t_b=40", 0), ("M_S", 1), ("t_b=40", 1)]
    done = [("M_S", 0.9), ("t_b=40", 0.5), ("M_S", 0.7), ("t_b=40", 0.7)]
    assert tune.reports(done, "worst") == pytest.approx([0.9, 0.5, 0.5, 0.6])
    assert tune.reports(done, "mean") == pytest.approx([0.9, 0.7, 0.65, 0.7])


def test_tune_settings_are_the_runners_settings(tune):
    for name in ("M_S", "m_t2", "t_b=40", "p3=0.10", "v_r=4", "E=800"):
        spec = tune.run_spec(_args(), name, 3, {"gamma": 0.99})
        assert spec.config() == setting_config(name)
        assert (spec.seed, spec.budget, spec.eval_slots) == (3, 300, 100)
        assert spec.hyperparameters == (("gamma", 0.99),)
    assert [tune.setting_label(n) for n in ("m_t2", "p3=0.10")] == ["M_T2", "p3=0.1"]
    with pytest.raises(ValueError, match="unknown sweep"):
        tune.setting_spec("speed=3")


def _fake_runner(tune, monkeypatch) -> None:
    """tune's runner, faked (no training): a run's average reward is ``learning_rate * 1000``
    less 0.1 per seed, 0.2 at ``t_b=40``."""

    def execute_many(specs, context, n_jobs=1):
        (spec,) = specs
        lr = dict(spec.hyperparameters)["learning_rate"]
        reward = lr * 1000 - 0.1 * spec.seed - (0.2 if spec.setting == "t_b=40" else 0.0)
        return [{"average_reward": reward, "train_seconds": 1.5}]

    monkeypatch.setattr(tune.runners, "execute_many", execute_many)


def _fake_study(tune, monkeypatch, args, n_trials=3) -> optuna.Study:
    """A study of ``n_trials`` trials of tune's objective on :func:`_fake_runner`."""
    _fake_runner(tune, monkeypatch)
    study = optuna.create_study(direction="maximize")
    for lr in (1e-4, 5e-4, 1e-3)[:n_trials]:
        study.enqueue_trial({**tune.entry_setting(), "learning_rate": lr})
    optima = {name: 1.0 for name in args.settings}
    study.optimize(tune.Objective(args, optima), n_trials=n_trials)
    return study


def test_tune_trials_report_the_objective_after_each_run(tune, monkeypatch, tmp_path):
    args = _args(settings=("M_S", "t_b=40"), objective="worst", out=tmp_path)
    study = _fake_study(tune, monkeypatch, args)
    trial = study.trials[1]  # learning rate 5e-4: 0.5 - 0.1 seed - 0.2 at t_b=40
    assert trial.user_attrs["ratio_t_b=40_seed1"] == pytest.approx(0.2)
    assert trial.user_attrs["train_seconds_M_S_seed0"] == 1.5
    assert list(trial.intermediate_values.values()) == pytest.approx([0.5, 0.3, 0.3, 0.25])
    assert trial.value == pytest.approx(0.25)


def test_tune_csv_imports_with_the_same_reports_and_refuses_another_study(
    tune, monkeypatch, tmp_path
):
    args = _args(settings=("M_S", "t_b=40"), objective="worst", out=tmp_path)
    study = _fake_study(tune, monkeypatch, args)
    path = tmp_path / "trials.csv"
    tune.export_csv(study, path)
    runs = tune.run_order(args.settings, args.seeds)
    copy = optuna.create_study(direction="maximize")
    assert tune.import_csv(copy, path, runs, "worst", 1e6) == 3
    for before, after in zip(study.trials, copy.trials, strict=True):
        assert after.params == before.params and after.value == pytest.approx(before.value)
        assert after.intermediate_values == pytest.approx(before.intermediate_values)
    # Another objective, other seeds, another search space: refused, naming the flags.
    with pytest.raises(ValueError, match="--objective"):
        tune.import_csv(optuna.create_study(), path, runs, "mean", 1e6)
    with pytest.raises(ValueError, match="no ratio_M_S_seed2: a study of other --settings or --"):
        runs_02 = tune.run_order(args.settings, [0, 2])
        tune.import_csv(optuna.create_study(), path, runs_02, "worst", 1e6)
    old = tmp_path / "old.csv"
    old.write_text("trial,state,value,gamma,reward_offset\n0,COMPLETE,0.9,0.995,0.4\n")
    with pytest.raises(ValueError, match="another space"):
        tune.import_csv(optuna.create_study(), old, runs, "worst", 1e6)


def test_tune_prunes_a_trial_above_the_cost_limit_before_any_run(tune, monkeypatch, tmp_path):
    entry = tune.entry_setting()
    limit = tune.gradient_samples_per_slot(entry)  # the shipped entry's, the default
    assert limit == pytest.approx(entry["gradient_steps_per_slot"] * entry["batch_size"])
    args = _args(out=tmp_path, max_gradient_samples_per_slot=limit)
    _fake_runner(tune, monkeypatch)
    study = optuna.create_study(direction="maximize")
    cheaper = {**entry, "batch_size": 64}
    dearer = {**entry, "gradient_steps_per_slot": entry["gradient_steps_per_slot"] * 1.5}
    for params in (entry, dearer, cheaper):
        study.enqueue_trial(params)
    study.optimize(tune.Objective(args, {"M_S": 1.0}), n_trials=3)
    same, above, below = study.trials
    assert same.state == below.state == optuna.trial.TrialState.COMPLETE
    assert above.state == optuna.trial.TrialState.PRUNED and not above.intermediate_values
    assert above.user_attrs == {"gradient_samples_per_slot": pytest.approx(1.5 * limit)}
    excess = [t.constraints[tune.COST_CONSTRAINT] for t in study.trials]
    assert excess == pytest.approx([0.0, 0.5, 64 / entry["batch_size"] - 1])
    # An imported study has the same constraints (TPE's infeasible trials), under its limit.
    path = tmp_path / "trials.csv"
    tune.export_csv(study, path)
    copy = optuna.create_study(direction="maximize")
    tune.import_csv(copy, path, tune.run_order(args.settings, args.seeds), "mean", limit / 2)
    assert [t.constraints[tune.COST_CONSTRAINT] for t in copy.trials] == pytest.approx(
        [2 * e + 1 for e in excess]
    )
    assert tune.protocol(args)["max_gradient_samples_per_slot"] == limit


def test_tune_study_keeps_its_runs(tune, monkeypatch):
    args = _args()
    study = optuna.create_study()
    assert tune.check_protocol(study, args) is None  # a new study takes the flags
    study.add_trial(optuna.trial.create_trial(value=0.9))
    assert tune.check_protocol(study, args) is None  # and goes on with the same
    assert "runs" in tune.check_protocol(study, _args(seeds=(0,)))
    assert "runs" in tune.check_protocol(study, _args(settings=("M_S", "M_T2")))
    assert "objective" in tune.check_protocol(study, _args(objective="worst"))
    with monkeypatch.context() as patch:  # the entry the trials override changed
        patch.setattr(tune.zoo, "entry_digest", lambda algo, env_id: "another entry")
        assert "entry" in tune.check_protocol(study, args)
    unrecorded = optuna.create_study()  # a protocol without the entry: refused, saying so
    unrecorded.add_trial(optuna.trial.create_trial(value=0.9))
    unrecorded.set_user_attr(
        "protocol", {k: v for k, v in tune.protocol(args).items() if k != "entry"}
    )
    assert "did not record the entry" in tune.check_protocol(unrecorded, args)
    earlier = optuna.create_study()
    earlier.add_trial(optuna.trial.create_trial(value=0.9))
    assert "earlier tune.py" in tune.check_protocol(earlier, args)


class _InlineProcess:
    """A tune.py worker run in this process (so the tests' fakes apply); ``exitcode`` 1 when
    it raised, as a spawned worker's would be."""

    def __init__(self, target, args):
        self.target, self.args, self.exitcode = target, args, None

    def start(self):
        try:
            self.target(*self.args)
        except Exception:
            self.exitcode = 1
        else:
            self.exitcode = 0

    def join(self):
        pass


@pytest.fixture
def no_workers(tune, monkeypatch):
    """tune.main may start no worker (a refused flag must stop it before)."""
    from types import SimpleNamespace

    def get_context(method):
        raise AssertionError("tune.main started workers")

    monkeypatch.setattr(tune, "multiprocessing", SimpleNamespace(get_context=get_context))


@pytest.fixture
def inline_tune(tune, monkeypatch):
    """tune.main with its workers in this process, the fake runner and every optimum 1.0."""
    from types import SimpleNamespace

    context = SimpleNamespace(Process=_InlineProcess)
    monkeypatch.setattr(
        tune, "multiprocessing", SimpleNamespace(get_context=lambda method: context)
    )
    monkeypatch.setattr(tune.envs, "solve", lambda config: SimpleNamespace(gain=1.0))
    _fake_runner(tune, monkeypatch)
    return tune


@pytest.mark.parametrize(
    ("settings", "message"),
    [(["speed=3"], "--settings: unknown sweep 'speed'; accepted"), (["M_S", "m_s"], "repeat")],
)
def test_tune_refuses_bad_settings_before_writing(
    tune, no_workers, tmp_path, capsys, settings, message
):
    out = tmp_path / "out"
    argv = ["--settings", *settings, "--out", str(out), "--n-jobs", "1"]
    with pytest.raises(SystemExit) as exit_:
        tune.main(argv)
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]
    assert not out.exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--trials", "0"], "--trials must be an integer >= 1, got 0"),
        (["--max-trials", "0"], "--max-trials must be an integer >= --trials (50), got 0"),
        (["--trials", "5", "--max-trials", "4"], "--max-trials must be an integer >= --trials"),
        (["--max-slots", "0"], "--max-slots must be an integer >= 1, got 0"),
        (["--eval-slots", "-5"], "--eval-slots must be an integer >= 1, got -5"),
        (["--seeds", "-1", "0"], "--seeds must be integers >= 0, got [-1, 0]"),
        (["--seeds", "1", "1"], "--seeds must not repeat a value"),
        (["--max-gradient-samples-per-slot", "0"], "must be a number > 0, got 0.0"),
        (["--max-gradient-samples-per-slot", "nan"], "must be a number > 0, got nan"),
    ],
)
def test_tune_refuses_bad_numbers_before_writing(
    tune, no_workers, tmp_path, capsys, flags, message
):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        tune.main([*flags, "--out", str(out), "--n-jobs", "1"])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]
    assert not out.exists()


def test_tune_max_trials_defaults_to_a_multiple_of_trials(inline_tune, tmp_path, capsys):
    out = tmp_path / "out"
    flags = ["--seeds", "0", "--max-slots", "300", "--eval-slots", "100", "--n-jobs", "1"]
    inline_tune.main(["--trials", "1", "--out", str(out), *flags])
    assert "1 complete, 0 pruned trials; best #0" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("column", "cell", "message"),
    [
        ("gamma", "0.5", "column gamma: '0.5' is not one of its choices ['0.99', '0.995', "),
        ("prioritized_replay", "yes", "column prioritized_replay: 'yes' is not one of its cho"),
        ("reward_rate_horizon", "many", "column reward_rate_horizon: 'many' is not a number"),
        ("learning_rate", "0.5", "column learning_rate: '0.5' is outside"),
    ],
)
def test_tune_csv_refuses_a_cell_outside_the_space_and_adds_no_trial(
    tune, monkeypatch, no_workers, tmp_path, capsys, column, cell, message
):
    args = _args(seeds=(0,), out=tmp_path)
    study = _fake_study(tune, monkeypatch, args)
    path = tmp_path / "trials.csv"
    tune.export_csv(study, path)
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    row = lines[2].split(",")  # trial 1: trial 0 is read, then refused with the file
    row[header.index(column)] = cell
    path.write_text("\n".join([*lines[:2], ",".join(row), *lines[3:]]) + "\n")
    copy = optuna.create_study(direction="maximize")
    with pytest.raises(ValueError, match="trial 1: " + message.replace("[", r"\[")) as error:
        tune.import_csv(copy, path, tune.run_order(args.settings, args.seeds), "mean", 1e6)
    assert str(cell) in str(error.value)
    assert copy.trials == []
    # On the command line: exit code 2, one line naming the column
    out = tmp_path / "out"
    argv = ["--import-csv", str(path), "--seeds", "0", "--max-slots", "300", "--eval-slots",
            "100", "--out", str(out), "--n-jobs", "1"]  # fmt: skip
    with pytest.raises(SystemExit) as exit_:
        tune.main(argv)
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]


#: tune.py's flags of the studies below: one seed, tiny budgets, one worker.
SMALL = ["--seeds", "0", "--max-slots", "300", "--eval-slots", "100", "--n-jobs", "1"]


def _tune_study(tune, tmp_path, trials: int) -> tuple[str, list[str]]:
    """Run tune.main (in process) to ``trials`` complete trials on a SQLite storage; return
    the storage URL and tune's flags."""
    url = f"sqlite:///{tmp_path / 'shared.db'}"
    # No cost limit in the space (<= 0.8 * 256): every sampled trial runs.
    flags = [*SMALL, "--storage", url, "--out", str(tmp_path / "out"),
             "--max-gradient-samples-per-slot", "1000"]  # fmt: skip
    tune.main(["--trials", str(trials), "--max-trials", str(trials), *flags])
    return url, flags


@pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")
def test_tune_leaves_the_live_trial_of_another_process_running(inline_tune, tmp_path):
    url, flags = _tune_study(inline_tune, tmp_path, trials=1)
    # Another process on the same storage runs trial 1, its heartbeat fresh
    storage = tuning.make_storage(url)
    other = optuna.load_study(study_name="d3ql_uav_ratio", storage=storage)
    live = other.ask()
    storage.record_heartbeat(live._trial_id)
    inline_tune.main(["--trials", "2", "--max-trials", "2", *flags])
    trials = load(url, "d3ql_uav_ratio").trials
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.RUNNING,
                                         TrialState.COMPLETE]  # fmt: skip
    assert trials[1].number == live.number


@pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")
def test_tune_retries_the_trial_of_a_killed_process(inline_tune, tmp_path, monkeypatch):
    monkeypatch.setattr(inline_tune, "HEARTBEAT_INTERVAL", 1)
    url, flags = _tune_study(inline_tune, tmp_path, trials=1)
    # A process started trial 1 and was killed: its heartbeat stops
    storage = tuning.make_storage(url, heartbeat_interval=1)
    killed = optuna.load_study(study_name="d3ql_uav_ratio", storage=storage)
    killed.enqueue_trial({**inline_tune.entry_setting(), "learning_rate": 5e-4})
    trial = killed.ask()
    params = inline_tune.sample(trial)
    storage.record_heartbeat(trial._trial_id)
    # Past the grace period (twice the interval) by over a second: SQLite's now() is in seconds
    time.sleep(3.5)
    inline_tune.main(["--trials", "2", "--max-trials", "2", *flags])
    trials = load(url, "d3ql_uav_ratio").trials
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL,
                                         TrialState.COMPLETE]  # fmt: skip
    assert trials[2].system_attrs["failed_trial"] == 1
    assert trials[2].params == params
    assert trials[2].value == pytest.approx(0.5)


def test_tune_without_a_complete_trial_ends_with_one_line(inline_tune, tmp_path, monkeypatch):
    def execute_many(specs, context, n_jobs=1):
        raise RuntimeError("the run failed")

    monkeypatch.setattr(inline_tune.runners, "execute_many", execute_many)
    with pytest.raises(SystemExit) as exit_:
        inline_tune.main(["--trials", "1", "--max-trials", "1", *SMALL, "--out", str(tmp_path)])
    assert str(exit_.value.code) == (
        "study d3ql_uav_ratio has no complete trial ({'FAIL': 1}; 1 of 1 workers failed, see "
        "their errors above): no best trial to print"
    )


@pytest.mark.slow
def test_a_trial_and_a_run_of_it_keep_the_policy_kwargs_the_trial_does_not_sample(tmp_path):
    from sb3_d3ql.cli import main as cli_main
    from sb3_d3ql.common.features import RBFFeaturesExtractor

    conf = tmp_path / "rbf_d3ql.yml"
    extractor = ("dict(features_extractor_class=RBFFeaturesExtractor, "
                 "features_extractor_kwargs=dict(n_centers=5))")  # fmt: skip
    conf.write_text(yaml.safe_dump({UAV: {**CONF[UAV], "policy_kwargs": extractor}}))
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    study = ("--storage", storage, "--study-name", "rbf")
    argv = ["train", "--conf-file", str(conf), *TINY_TRIAL, "--n-trials", "1", *study,
            "--optimization-log-path", str(tmp_path / "trials"),
            "-f", str(tmp_path / "logs")]  # fmt: skip
    assert cli_main(argv) == 0
    (trial,) = load(storage, "rbf").trials
    assert trial.user_attrs[tuning.ENTRY_POLICY_KWARGS_ATTR] == extractor  # what it went over
    arch = {"small": [64, 64], "medium": [256, 256], "big": [400, 300]}[trial.params["net_arch"]]
    (path,) = (tmp_path / "trials").rglob("best_model.zip")
    runs = [D3QL.load(path)]
    # A run of the trial (--trial-id) trains what the trial trained.
    argv = ["train", "--conf-file", str(conf), "--algo", "d3ql", "--env", UAV, "-n", "30",
            *study, "--trial-id", "0", "-f", str(tmp_path / "run"), "--no-progress"]  # fmt: skip
    assert cli_main(argv) == 0
    runs.append(D3QL.load(next((tmp_path / "run").glob(f"d3ql/{UAV}_1/{UAV}.zip"))))
    for model in runs:
        assert isinstance(model.q_net.features_extractor, RBFFeaturesExtractor)  # the entry's
        assert model.q_net.features_extractor.features_dim == 3 + 3 * 5
        assert model.policy.net_arch == arch  # the trial's
        aggregation = trial.params["dueling_aggregation"]
        assert model.q_net.dueling_aggregation == aggregation


def test_a_trials_policy_kwargs_go_over_the_entrys_string_as_a_string():
    from torch import nn

    entry = "dict(net_arch=[128], features_extractor_class=RBFFeaturesExtractor)"
    merged = tuning.policy_kwargs_over_entry(entry, {"net_arch": [64, 64]})
    assert merged == f"dict({entry}, **{{'net_arch': [64, 64]}})"
    namespace = {"RBFFeaturesExtractor": "the class"}
    expected = {"net_arch": [64, 64], "features_extractor_class": "the class"}
    assert eval(merged, namespace) == expected
    # Not literals (a class), or no entry string: the trial's own, as rl-zoo3 has it.
    trial = {"net_arch": [64], "activation_fn": nn.Tanh}
    assert tuning.policy_kwargs_over_entry(entry, trial) is trial
    assert tuning.policy_kwargs_over_entry(None, {"net_arch": [64]}) == {"net_arch": [64]}
