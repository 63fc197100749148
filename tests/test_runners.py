"""The reproduce runners train every learner through its zoo entry (one runner)."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import envs
from sb3_d3ql import D3QL, LearningCurveCallback, zoo
from sb3_d3ql.experiments import runners
from sb3_d3ql.experiments.runners import RunContext, RunSpec, execute

#: A tiny budget for the decision-level entry (the shipped values otherwise).
TINY_HP = (("buffer_size", 2000), ("learning_starts", 50), ("target_update_interval", 50))


def test_a_sweep_run_trains_the_zoo_entry_on_its_own_setting(tmp_path):
    spec = RunSpec("t_b", "d3ql", 0, sweep="t_b", value=45.0, budget=800, eval_slots=300,
                   hyperparameters=TINY_HP)  # fmt: skip
    run = runners._training(spec, "d3ql", RunContext(tmp_path))
    assert run.env_kwargs == {"t_b": 45}  # merged over the entry's env_kwargs by the manager
    assert run.max_slots == 800 and run.n_timesteps is None
    nora = runners._training(spec, "d3ql", RunContext(tmp_path), allow_return=False)
    assert nora.env_kwargs["allow_return"] is False
    assert nora.folder != run.folder
    nora_spec = RunSpec("t_b", "d3ql_nora", 0, sweep="t_b", value=45.0, budget=800)
    assert runners.model_path(nora_spec, RunContext(tmp_path)).parent.parent.parent == (
        runners._training(nora_spec, "d3ql", RunContext(tmp_path), allow_return=False).folder
    )
    # A per-slot entry has no slot budget: its budget is its model steps.
    qlearning = runners._training(spec, "qlearning", RunContext(tmp_path))
    assert qlearning.n_timesteps == 800 and qlearning.max_slots is None

    record = execute(spec, RunContext(tmp_path))
    assert record["zoo_algo"] == "d3ql" and 800 <= record["training_slots"] < 800 + 200
    assert record["model_steps"] < record["training_slots"]  # decisions, not slots
    model = D3QL.load(run.model_path)
    assert runners.model_path(spec, RunContext(tmp_path)) == run.model_path
    with pytest.raises(ValueError, match="'lowest' is not a learner"):
        runners.model_path(RunSpec("t_b", "lowest", 0), RunContext(tmp_path))
    # The saved model replays 15-m decisions of the setting it learned.
    replay = model.decision_format["replay_kwargs"]
    assert replay["segment"] == 15 and replay["config"]["t_b"] == 45


def test_the_curve_counts_training_slots_on_a_decision_env():
    env = envs.wrappers.make_decision_env(max_episode_steps=100)
    model = D3QL("MlpPolicy", env, learning_starts=10**6, seed=0)
    curve = LearningCurveCallback(envs.UAVConfig.source(), eval_freq=200, n_slots=50,
                                  unit="slots")  # fmt: skip
    model.learn(600, callback=curve)
    assert curve.slots[0] == 0 and curve.steps[0] == 0
    # One evaluation at each 200-slot mark, passed by less than one decision.
    marks = np.array(curve.slots[1:])
    assert len(marks) >= 3
    assert np.all(marks >= 200 * np.arange(1, len(marks) + 1))
    assert np.all(np.diff(marks) > 0)
    assert curve.slots[-1] > curve.steps[-1]  # several slots per decision
    with pytest.raises(ValueError, match="unit must be one of"):
        LearningCurveCallback(envs.UAVConfig.source(), eval_freq=1, unit="decisions")


def test_d3ql_tl_transfers_from_the_d3ql_run_of_its_setting_and_reuses_it(tmp_path):
    context = RunContext(tmp_path)
    tl = RunSpec("t_b", "d3ql_tl", 0, sweep="t_b", value=20.0, budget=400, eval_slots=200,
                 hyperparameters=TINY_HP, source_budget=600)  # fmt: skip
    record = execute(tl, context)
    source = runners.tl_source(tl)
    assert record["source_key"] == source.key and source.budget == 600
    assert 400 <= record["training_slots"] < 600  # the target's own slots
    # The sweep's D3QL run of that seed is the source: it is loaded, not trained again.
    source_model = runners._training(source, "d3ql", context).model_path
    saved = source_model.stat().st_mtime_ns
    d3ql = execute(source, context)
    assert source_model.stat().st_mtime_ns == saved
    assert d3ql["train_seconds"] > 0 and record["train_seconds"] > 0
    # The target's buffer starts with the source's experiences near the station.
    target = runners._training(tl, "d3ql", context)
    from stable_baselines3.common.save_util import load_from_pkl

    buffer = load_from_pkl(target.replay_buffer_path)
    station = np.asarray(envs.UAVConfig.source().station) / envs.UAVConfig.source().area_size
    first = buffer.observations[0, 0, :2]
    assert np.hypot(*(first - station)) * envs.UAVConfig.source().area_size <= runners.TL_RADIUS
    assert isinstance(gym.make(envs.DECISION_ENV_ID), gym.Env)


def test_a_changed_zoo_entry_makes_new_learner_runs(tmp_path, monkeypatch):
    import shutil

    configs = tmp_path / "configs"
    shutil.copytree(runners.zoo.config_dir(), configs)
    monkeypatch.setenv(runners.zoo.CONFIG_DIR_ENV, str(configs))
    d3ql, fixed = RunSpec("convergence", "d3ql", 0, budget=100), RunSpec("convergence", "lowest")
    keys = (d3ql.key, d3ql.train_key, fixed.key)
    text = (configs / "d3ql.yml").read_text()
    assert "learning_rate: !!float 2.877e-4" in text
    (configs / "d3ql.yml").write_text(text.replace("2.877e-4", "3e-4", 1))
    assert d3ql.key != keys[0] and d3ql.train_key != keys[1]
    assert fixed.key == keys[2]  # a fixed speed does not train


def test_a_sweep_point_at_m_s_trains_as_m_s():
    # t_b = 10 is M_S itself: its D3QL and D3QL-TL are M_S's trainings (one model each), under
    # run keys of their own; t_b = 20 is another env.
    at_ms = RunSpec("t_b", "d3ql", 3, sweep="t_b", value=10.0, budget=100)
    tl = RunSpec("t_b", "d3ql_tl", 3, sweep="t_b", value=10.0, budget=100, source_budget=100)
    ms = RunSpec("convergence", "d3ql", 3, budget=100)
    ms_tl = RunSpec("convergence", "d3ql_tl", 3, budget=100)
    assert at_ms.train_key == ms.train_key and at_ms.key != ms.key
    assert tl.train_key == ms_tl.train_key and tl.key != ms_tl.key
    other = RunSpec("t_b", "d3ql", 3, sweep="t_b", value=20.0, budget=100)
    assert other.train_key != ms.train_key
    # A source of another budget is another training.
    short = RunSpec("t_b", "d3ql_tl", 3, sweep="t_b", value=10.0, budget=100, source_budget=50)
    assert short.train_key != ms_tl.train_key


def test_a_run_shows_the_slot_progress_bar_only_when_asked(tmp_path, capsys):
    spec = RunSpec("convergence", "d3ql", 0, budget=500, eval_slots=100, hyperparameters=TINY_HP)
    execute(spec, RunContext(tmp_path / "quiet"))
    assert "slot" not in capsys.readouterr().err
    execute(spec, RunContext(tmp_path / "shown", progress=True))
    assert "500/500" in capsys.readouterr().err


@pytest.mark.slow
def test_runs_in_child_processes_give_the_records_of_this_process(tmp_path):
    spec = RunSpec("convergence", "d3ql", 3, budget=600, eval_slots=500, hyperparameters=TINY_HP)
    context = RunContext(tmp_path)
    (child,) = runners.execute_many([spec], context)
    assert child["peak_memory_mib"] > 50 and child["train_seconds"] > 0
    model = runners._training(spec, "d3ql", context).model_path
    saved = model.stat().st_mtime_ns
    here = execute(spec, context)  # the model the child trained, reused and scored here
    assert model.stat().st_mtime_ns == saved
    assert child["average_reward"] == here["average_reward"]
    assert child["model_steps"] == here["model_steps"]
    assert child["train_seconds"] == here["train_seconds"]  # the time of the training
    with pytest.raises(ValueError, match="n_jobs must be an integer >= 1"):
        runners.execute_many([spec], context, n_jobs=0)


def test_a_policy_transfer_keeps_the_transferred_rate_for_the_rates_horizon():
    from sb3_d3ql.experiments.runners import keep_transferred_rate

    rate = "sb3_d3ql.common.reward_rate.GreedyRewardRate"
    budget = {"sb3_d3ql.common.callbacks.StopTrainingOnSlotBudget": {"max_slots": 10}}
    kept = keep_transferred_rate(["Metrics", budget, {rate: {"horizon": 500}}])
    assert kept[:2] == ["Metrics", budget]
    assert kept[2] == {rate: {"horizon": 500, "initial": None, "prior_slots": 500}}
    # The entry's own callbacks, as D3QL-TL by policy or hybrid transfer trains with them.
    entry = zoo.entry("d3ql", runners.ZOO_ENV_ID)
    (item,) = [c for c in keep_transferred_rate(zoo.entry_callbacks(entry)) if rate in str(c)]
    assert item[rate]["initial"] is None and item[rate]["prior_slots"] > 0


def test_a_model_saved_without_its_replay_buffer_is_trained_again(tmp_path):
    # rl-zoo3 saves the model, then the buffer: a crash between the two leaves no buffer, which
    # a D3QL-TL run of this source would need.
    spec = RunSpec("convergence", "d3ql", 0, budget=400, eval_slots=100, hyperparameters=TINY_HP)
    run = runners._training(spec, "d3ql", RunContext(tmp_path))
    execute(spec, RunContext(tmp_path))
    assert run.replay_buffer_path.is_file()
    run.replay_buffer_path.unlink()
    (run.run_folder / "stale.txt").write_text("left by the crashed training")
    execute(spec, RunContext(tmp_path))
    assert run.replay_buffer_path.is_file() and run.model_path.is_file()
    assert not (run.run_folder / "stale.txt").exists()  # started afresh
    stamp = run.model_path.stat().st_mtime_ns
    execute(spec, RunContext(tmp_path))  # complete: reused, not trained again
    assert run.model_path.stat().st_mtime_ns == stamp


@pytest.mark.parametrize("algorithm", ["q_learning", "d3ql"])
def test_a_training_that_ctrl_c_stopped_leaves_no_model_and_is_trained_again(
    tmp_path, monkeypatch, algorithm
):
    """rl-zoo3 ends training quietly on Ctrl-C and saves the partial model: the run must not
    take it for the finished one."""
    from sb3_d3ql.common.callbacks import UAVMetricsCallback
    from sb3_d3ql.zoo.train import TrainingInterrupted

    spec = RunSpec("convergence", algorithm, 0, budget=400, eval_slots=100,
                   hyperparameters=TINY_HP if algorithm == "d3ql" else ())  # fmt: skip
    run = runners.model_path(spec, RunContext(tmp_path))
    real_step = UAVMetricsCallback._on_step

    def ctrl_c(self):
        if self.n_calls == 3:
            raise KeyboardInterrupt
        return real_step(self)

    monkeypatch.setattr(UAVMetricsCallback, "_on_step", ctrl_c)
    with pytest.raises(TrainingInterrupted, match="interrupted after 3 model steps"):
        execute(spec, RunContext(tmp_path))
    assert not run.parent.exists()  # no partial model, no train_seconds.txt
    monkeypatch.setattr(UAVMetricsCallback, "_on_step", real_step)
    record = execute(spec, RunContext(tmp_path))
    assert run.is_file() and record["training_slots"] >= 400


def test_a_curve_left_by_a_training_that_never_saved_its_model_is_not_reused(tmp_path):
    context = RunContext(tmp_path)
    curved = RunSpec("convergence", "d3ql", 0, budget=400, eval_slots=100, curve_points=3,
                     curve_eval_slots=50, hyperparameters=TINY_HP)  # fmt: skip
    plain = dataclasses.replace(curved, curve_points=0, curve_eval_slots=0)
    run = runners._training(curved, "d3ql", context)
    assert runners._training(plain, "d3ql", context).folder == run.folder  # one training
    # A training with the curve was killed after its first point; then a run of the same
    # training without a curve trains the model.
    run.folder.mkdir(parents=True)
    partial = runners._curve_path(curved, run.folder)
    partial.write_text("timesteps,slots,average_reward\n0,0,-0.5\n")
    execute(plain, context)
    assert run.model_path.is_file()
    record = execute(curved, context)
    assert len(record["curve"]) == 3 and record["curve"][0][1] != -0.5
