"""rl-zoo3 integration: registration, the sampler, the per-slot statistic, configs, end to end."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import optuna
import pytest
import yaml
from stable_baselines3.common.monitor import Monitor

import envs
from sb3_d3ql import D3QL, zoo
from sb3_d3ql.qlearning import QLearning
from sb3_d3ql.zoo import tuning
from sb3_d3ql.zoo.train import zoo_argv

UAV_IDS = tuple(envs.ENV_IDS)
CONFIGS = {"d3ql": "D3QL", "dqn": "DQN", "qrdqn": "QRDQN", "qlearning": "QLearning"}

ROOT = Path(__file__).resolve().parents[1]


def cli(*args: str) -> list[str]:
    """The ``sb3-d3ql`` console script (or its module when the script is not on PATH)."""
    script = shutil.which("sb3-d3ql", path=os.path.dirname(sys.executable))
    return [script, *args] if script else [sys.executable, "-m", "sb3_d3ql.cli", *args]


def test_register_fills_the_zoo_tables_in_place():
    from rl_zoo3 import ALGOS
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_CONVERTER, HYPERPARAMS_SAMPLER
    from stable_baselines3 import DQN

    zoo.register()
    zoo.register()  # idempotent
    assert ALGOS["d3ql"] is D3QL
    assert ALGOS["qlearning"] is QLearning
    assert HYPERPARAMS_SAMPLER["qlearning"] is tuning.sample_qlearning_params
    assert ALGOS["dqn"] is DQN  # the zoo's own entries are untouched
    assert HYPERPARAMS_SAMPLER["d3ql"] is tuning.sample_d3ql_params
    assert HYPERPARAMS_CONVERTER["d3ql"] is tuning.convert_d3ql_params
    # The zoo's modules see the same dicts (their names were imported before register())
    import rl_zoo3.exp_manager as exp_manager

    assert exp_manager.ALGOS["d3ql"] is D3QL
    assert exp_manager.HYPERPARAMS_SAMPLER["d3ql"] is tuning.sample_d3ql_params
    for env_id in UAV_IDS:
        assert env_id in gym.envs.registry


def test_sampler_gives_valid_d3ql_kwargs_over_its_space():
    """Every sampled point builds a D3QL; the zoo conventions are converted as documented."""
    env = gym.make("UAVDataCollection-v0")
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    gammas, aggregations, double_qs = [], set(), set()
    for _ in range(24):
        trial = study.ask()
        kwargs = tuning.sample_d3ql_params(trial, 0, 1, {})
        assert set(kwargs["policy_kwargs"]) == {"net_arch", "dueling_aggregation"}
        assert kwargs["gradient_steps"] == trial.params["gradient_steps"]  # not train_freq
        assert kwargs["batch_size"] == 2 ** trial.params["batch_size_pow"]
        assert kwargs["gamma"] == pytest.approx(trial.user_attrs["gamma"])
        assert trial.user_attrs["worker"] == tuning.worker_name()
        model = D3QL("MlpPolicy", env, device="cpu", **{**kwargs, "buffer_size": 100})
        assert (
            model.policy.q_net.dueling_aggregation == kwargs["policy_kwargs"]["dueling_aggregation"]
        )
        assert model.double_q is kwargs["double_q"]
        gammas.append(kwargs["gamma"])
        aggregations.add(kwargs["policy_kwargs"]["dueling_aggregation"])
        double_qs.add(kwargs["double_q"])
        study.tell(trial, 0.0)
    assert min(gammas) >= 0.9 and max(gammas) < 1.0
    assert any(g >= 0.99 for g in gammas)
    assert aggregations == {"mean", "max"} and double_qs == {True, False}


def test_qlearning_sampler_gives_valid_kwargs():
    env = gym.make("UAVDataCollection-v0")
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    for _ in range(10):
        trial = study.ask()
        kwargs = tuning.sample_qlearning_params(trial, 0, 1, {})
        assert kwargs == tuning.convert_qlearning_params(trial.params)
        model = QLearning("TabularPolicy", env, **kwargs)
        assert model.gamma == pytest.approx(trial.user_attrs["gamma"])
        assert 0.9 <= model.gamma < 1.0
        study.tell(trial, 0.0)


def test_converter_reads_back_a_trials_params():
    """``--trial-id`` loads params through HYPERPARAMS_CONVERTER: same kwargs as the sampler."""
    trial = optuna.trial.FixedTrial(
        {
            "one_minus_gamma": 0.005,
            "learning_rate": 3e-4,
            "batch_size_pow": 6,
            "buffer_size": 50_000,
            "learning_starts": 1_000,
            "exploration_fraction": 0.2,
            "exploration_final_eps": 0.02,
            "target_update_interval": 500,
            "train_freq": 8,
            "gradient_steps": 2,
            "n_steps": 3,
            "net_arch": "medium",
            "dueling_aggregation": "max",
            "double_q": False,
        }
    )
    sampled = tuning.sample_d3ql_params(trial, 0, 1, {})
    assert sampled == tuning.convert_d3ql_params(trial.params)
    assert sampled["gamma"] == pytest.approx(0.995)
    assert sampled["policy_kwargs"] == {"net_arch": [256, 256], "dueling_aggregation": "max"}
    assert sampled["gradient_steps"] == 2 and sampled["train_freq"] == 8
    assert sampled["n_steps"] == 3 and sampled["double_q"] is False


def test_per_slot_statistic_is_return_over_length():
    slots = 37
    rewards, info, truncated, steps = [], {}, False, 0
    env = zoo.PerSlotEpisodeStatistics(
        Monitor(gym.make("UAVDataCollection-v0", max_episode_steps=slots))
    )
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    while not truncated:
        _, reward, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        rewards.append(reward)
        steps += 1
        assert not terminated
        if not truncated:
            assert "episode" not in info
    assert steps == slots
    assert info["episode"]["l"] == slots
    assert info["episode"]["return"] == pytest.approx(sum(rewards), abs=1e-5)
    assert info["episode"]["r"] == pytest.approx(sum(rewards) / slots, abs=1e-6)


def test_train_argv_defaults_only_fill_absent_flags(tmp_path):
    argv = ["--algo", "d3ql", "--env", "UAVDataCollection-v0", "--env-kwargs", "t_b:20"]
    out = zoo_argv(argv)
    assert out[: len(argv)] == argv
    extra = out[len(argv) :]
    assert extra[extra.index("--conf-file") + 1] == str(zoo.config_dir() / "d3ql.yml")
    assert extra[extra.index("--eval-episodes") + 1] == "1"
    assert "--eval-env-kwargs" not in extra  # the manager derives them (tests/test_train.py)
    assert "--storage" not in extra  # no -optimize

    # Explicit flags win; -optimize gets a persistent storage and a fixed study name
    argv = [
        "--algo",
        "dqn",
        "--env",
        "UAVDataCollectionArrival-v0",
        "-conf",
        "my.yml",
        "--eval-episodes",
        "3",
        "-optimize",
        "-f",
        str(tmp_path),
    ]
    extra = zoo_argv(argv)[len(argv) :]
    assert "--conf-file" not in extra and "--eval-episodes" not in extra
    assert extra[extra.index("--storage") + 1] == f"sqlite:///{tmp_path.resolve()}/dqn/optuna.db"
    assert extra[extra.index("--study-name") + 1] == "dqn_UAVDataCollectionArrival-v0"

    # Another setting or budget gets a study of its own; the same command, the same study
    def study_name(*flags):
        extra = zoo_argv(["--algo", "d3ql", "--env", "UAVDataCollection-v0", "-optimize", *flags])
        return extra[extra.index("--study-name") + 1]

    assert study_name() == "d3ql_UAVDataCollection-v0"
    assert study_name("--env-kwargs", "v_r:3", "t_b:30", "-n", "5000") == (
        "d3ql_UAVDataCollection-v0_t_b:30,v_r:3_n5000"
    )
    assert study_name("-n", "5000", "--env-kwargs", "t_b:30", "v_r:3") == study_name(
        "--env-kwargs", "v_r:3", "t_b:30", "-n", "5000"
    )
    assert study_name("--env-kwargs", "t_b:40") != study_name("--env-kwargs", "t_b:30")
    # rl-zoo3 keeps the last of a repeated key: so does the name
    assert study_name("--env-kwargs", "t_b:30", "t_b:40") == study_name("--env-kwargs", "t_b:40")
    assert study_name("--study-name", "mine", "--env-kwargs", "t_b:40") == "mine"

    # Non-UAV env with an algorithm rl-zoo3 ships: nothing is added
    assert zoo_argv(["--algo", "dqn", "--env", "CartPole-v1"]) == [
        "--algo",
        "dqn",
        "--env",
        "CartPole-v1",
    ]


@pytest.mark.parametrize("algo", sorted(CONFIGS))
def test_configs_have_every_uav_entry_and_build_their_model(algo):
    """Each entry is read and preprocessed by the zoo's own code, then builds its algorithm."""
    from rl_zoo3.exp_manager import ExperimentManager
    from rl_zoo3.utils import ALGOS

    zoo.register()
    path = zoo.config_dir() / f"{algo}.yml"
    entries = yaml.safe_load(path.read_text())
    expected = set(UAV_IDS) | ({"CartPole-v1"} if algo == "d3ql" else set())
    assert expected <= set(entries)
    for env_id in sorted(expected):
        manager = ExperimentManager(None, algo, env_id, "unused", config=str(path), n_timesteps=10)  # type: ignore[arg-type]
        hyperparams, _ = manager.read_hyperparameters()
        hyperparams, wrapper, callbacks, _ = manager._preprocess_hyperparams(hyperparams)
        if env_id in UAV_IDS:
            assert wrapper is not None
            assert isinstance(wrapper(gym.make(env_id)), zoo.PerSlotEpisodeStatistics)
            names = [type(c).__name__ for c in callbacks]
            assert names[0] == "UAVMetricsCallback"
            if algo == "d3ql":  # the paper's budget, in slots (not decisions)
                # The reward rate and the gradient steps come from the setting's own slots, the
                # model from its best-scored snapshot.
                assert names[1:] == [
                    "StopTrainingOnSlotBudget",
                    "GreedyRewardRate",
                    "GradientStepsPerSlot",
                    "GreedyEvaluationSnapshot",
                ]
                assert callbacks[1].max_slots == 150_000 and callbacks[1].progress
                assert hyperparams["reward_centering"] and hyperparams["centering_step_size"] == 0
            else:
                assert names == ["UAVMetricsCallback"]
        if "buffer_size" in hyperparams:
            hyperparams["buffer_size"] = 100
        model = ALGOS[algo](env=gym.make(env_id), device="cpu", **hyperparams)
        assert type(model).__name__ == CONFIGS[algo]


@pytest.mark.slow
def test_end_to_end_train_then_load_and_evaluate(tmp_path):
    """``sb3-d3ql train`` on M_S for 2000 steps; the saved model loads with D3QL.load."""
    eval_slots = 1000
    subprocess.run(
        cli(
            "train",
            "--algo",
            "d3ql",
            "--env",
            "UAVDataCollection-v0",
            "-n",
            "2000",
            "--seed",
            "3",
            "--eval-freq",
            "1000",
            "--eval-env-kwargs",
            f"max_episode_steps:{eval_slots}",
            "--save-freq",
            "1000",
            "--num-threads",
            "1",
            "-params",
            "learning_starts:100",
        ),
        cwd=tmp_path,
        check=True,
        capture_output=True,
    )
    run = tmp_path / "logs" / "d3ql" / "UAVDataCollection-v0_1"
    model = D3QL.load(run / "UAVDataCollection-v0.zip", device="cpu")
    entry = yaml.safe_load((zoo.config_dir() / "d3ql.yml").read_text())["UAVDataCollection-v0"]
    policy_kwargs = zoo.policy_kwargs(entry["policy_kwargs"])
    # SB3 collects whole train_freq chunks: learn(2000) stops at the first multiple >= 2000
    assert 2000 <= model.num_timesteps < 2000 + entry["train_freq"]
    assert model.learning_starts == 100  # -params overrides the YAML
    assert model.gamma == pytest.approx(entry["gamma"])
    assert model.double_q is entry["double_q"]
    assert model.policy.q_net.dueling_aggregation == policy_kwargs["dueling_aggregation"]
    assert model._n_updates > 0
    # Checkpoints (--save-freq) and evaluations (--eval-freq) of the zoo's own callbacks
    assert (run / "rl_model_1000_steps.zip").is_file()
    assert (run / "rl_model_2000_steps.zip").is_file()
    evaluations = np.load(run / "evaluations.npz")
    np.testing.assert_array_equal(evaluations["timesteps"], [1000, 2000])
    np.testing.assert_array_equal(evaluations["ep_lengths"], [[eval_slots], [eval_slots]])
    # Per-slot averages (PerSlotEpisodeStatistics), not 1500-slot returns
    config = envs.UAVConfig.source()
    assert np.all(evaluations["results"] >= config.r_b_floor)
    assert np.all(evaluations["results"] <= config.omega + config.w1)
    # The loaded greedy policy, in the paper's metric, and the zoo's record of the same policy
    result = envs.evaluate(model, "M_S", n_slots=eval_slots, seed=0)
    assert config.r_b_floor <= result.average_reward <= config.omega + config.w1
    assert result.n_slots == eval_slots

    enjoy = subprocess.run(
        cli(
            "enjoy",
            "--algo",
            "d3ql",
            "--env",
            "UAVDataCollection-v0",
            "--no-render",
            "-n",
            "300",
            "--deterministic",
        ),
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert enjoy.returncode == 0, enjoy.stderr[-2000:]
    assert "Loading" in enjoy.stdout and str(Path("logs/d3ql")) in enjoy.stdout


def test_transfer_callback_declared_in_yaml_makes_a_d3ql_tl_run(tmp_path, monkeypatch):
    """A D3QL-TL run is one config entry: ``sb3_d3ql.TransferCallback`` under ``callback:``."""
    from stable_baselines3.common.save_util import load_from_pkl

    from sb3_d3ql.zoo.train import main

    monkeypatch.chdir(tmp_path)
    quiet = ["--eval-freq", "-1", "--verbose", "0", "--seed", "0", "--save-replay-buffer"]
    main(["--algo", "d3ql", "--env", "UAVDataCollection-v0", "-n", "400", *quiet])
    source = tmp_path / "logs" / "d3ql" / "UAVDataCollection-v0_1"

    entries = yaml.safe_load((zoo.config_dir() / "d3ql.yml").read_text())
    # Experience transfer needs 1-step transitions in the target buffer
    target = {**entries["UAVDataCollectionTrajectory-v0"], "n_steps": 1}
    target["callback"] = [
        "sb3_d3ql.common.callbacks.UAVMetricsCallback",
        {
            "sb3_d3ql.TransferCallback": {
                "source": str(source / "UAVDataCollection-v0.zip"),
                "mode": "hybrid",
                "experiences": str(source / "replay_buffer.pkl"),
                "n_experiences": 300,
            }
        },
    ]
    conf = tmp_path / "tl.yml"
    conf.write_text(yaml.safe_dump({"UAVDataCollectionTrajectory-v0": target}))
    # No gradient step in the target run: its weights are the transferred ones
    override = ["--conf-file", str(conf), "-params", "learning_starts:100000"]
    main(
        [
            "--algo",
            "d3ql",
            "--env",
            "UAVDataCollectionTrajectory-v0",
            "-n",
            "200",
            *quiet,
            *override,
        ]
    )
    run = tmp_path / "logs" / "d3ql" / "UAVDataCollectionTrajectory-v0_1"
    source_model = D3QL.load(source / "UAVDataCollection-v0.zip", device="cpu")
    target_model = D3QL.load(run / "UAVDataCollectionTrajectory-v0.zip", device="cpu")
    # The online network is the source's; it also initialises the target network
    source_state = source_model.policy.state_dict()
    target_state = target_model.policy.state_dict()
    online = [name for name in source_state if name.startswith("q_net.")]
    assert online
    for name in online:
        np.testing.assert_array_equal(source_state[name].numpy(), target_state[name].numpy())
        target_name = "q_net_target." + name.removeprefix("q_net.")
        np.testing.assert_array_equal(source_state[name].numpy(), target_state[target_name].numpy())
    # 300 source experiences, then the target's own 200 slots
    source_buffer = load_from_pkl(source / "replay_buffer.pkl")
    target_buffer = load_from_pkl(run / "replay_buffer.pkl")
    assert target_buffer.pos == 300 + target_model.num_timesteps
    transferred = target_buffer.observations[:300, 0]
    source_rows = {tuple(o) for o in source_buffer.observations[: source_buffer.pos, 0]}
    assert all(tuple(o) in source_rows for o in transferred)


def test_the_zoo_guides_d3ql_tl_files_train_the_target_from_the_source(tmp_path, monkeypatch):
    """``tl.yml`` and ``tl.py`` of docs/zoo.md, as written, with the guide's commands."""
    import re

    from sb3_d3ql.zoo.train import main

    text = (ROOT / "docs" / "zoo.md").read_text()
    section = text.split("## Transfer learning (D3QL-TL) as one config entry", 1)[1]
    (tmp_path / "tl.yml").write_text(re.search(r"```yaml\n(.*?)```", section, re.S).group(1))
    (tmp_path / "tl.py").write_text(re.search(r"```python\n(.*?)```", section, re.S).group(1))
    commands = re.search(r"```bash\n(sb3-d3ql train .*?)```", section, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    quiet = ["--eval-freq", "-1", "--verbose", "0", "--seed", "0"]
    # A source of 1 200 decisions (the guide's 1 000 experiences), a target of 200.
    for command, n in zip(commands.splitlines(), ("1200", "200"), strict=True):
        main([*command.split()[2:], "-n", n, *quiet, "--save-replay-buffer"])
    source = D3QL.load(
        tmp_path / "logs/d3ql/UAVDataCollection-v0_1/UAVDataCollection-v0.zip", device="cpu"
    )
    run = tmp_path / "logs" / "d3ql" / "UAVDataCollectionTrajectory-v0_1"
    target = D3QL.load(run / "UAVDataCollectionTrajectory-v0.zip", device="cpu")

    # The shipped entry's decisions and encoding, trained from the first step on the transfer.
    def decisions(model):  # the decision format without the scenario it replays in
        replay = {k: v for k, v in model.decision_format["replay_kwargs"].items() if k != "config"}
        return {**model.decision_format, "replay_kwargs": replay}

    assert decisions(target) == decisions(source) and target.gamma == source.gamma
    assert target.decision_format["replay_kwargs"]["config"]["zone_lengths"] == [80, 80]
    assert type(target.policy.features_extractor) is type(source.policy.features_extractor)
    assert target.learning_starts == 0 and target._n_updates > 0
    target.load_replay_buffer(run / "replay_buffer.pkl")
    assert target.replay_buffer.pos == 1000 + target.num_timesteps


def test_every_uav_entry_trains_for_the_papers_budget():
    from sb3_d3ql.experiments.presets import PAPER_BUDGET

    env_id = "UAVDataCollection-v0"
    assert zoo.slot_budget(zoo.entry("d3ql", env_id)) == PAPER_BUDGET  # slots
    for algo in ("dqn", "qrdqn", "qlearning"):  # per-slot entries: one step, one slot
        assert zoo.entry(algo, env_id)["n_timesteps"] == PAPER_BUDGET, algo


@pytest.mark.parametrize("env_id", UAV_IDS)
def test_the_qrdqn_entry_is_the_tuned_dqn_entry_with_quantiles(env_id):
    """``qrdqn.yml`` is not tuned: it repeats ``dqn.yml`` (YAML anchors do not cross files)."""
    dqn, qrdqn = zoo.entry("dqn", env_id), zoo.entry("qrdqn", env_id)
    dqn_net, qrdqn_net = dqn.pop("policy_kwargs"), qrdqn.pop("policy_kwargs")
    assert qrdqn == dqn
    assert qrdqn_net == dqn_net.replace(")", ", n_quantiles=25)")
