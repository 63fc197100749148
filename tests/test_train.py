"""``sb3-d3ql train`` and ``train_model``: env kwargs merged over the entry's, slot budgets met
or refused, bad input refused in one line before anything is written."""

from __future__ import annotations

import pytest
import yaml
from torch import nn

import envs
from sb3_d3ql import D3QL, zoo
from sb3_d3ql.cli import main as cli_main
from sb3_d3ql.zoo import tuning
from sb3_d3ql.zoo.train import (
    UAV_EVAL_SLOTS,
    BudgetNotMetError,
    ExperimentManager,
    train_model,
)

ENV_ID = "UAVDataCollection-v0"
TINY = ["-params", "learning_starts:20", "buffer_size:500"]


def _config(folder):
    """The ``config.yml`` rl-zoo3 saved for the one d3ql run in ``folder``."""
    (path,) = folder.glob(f"d3ql/{ENV_ID}_1/{ENV_ID}/config.yml")
    return dict(yaml.unsafe_load(path.read_text()))


def _manager(tmp_path, **kwargs):
    zoo.register()
    config = str(zoo.default_config("d3ql", ENV_ID))
    return ExperimentManager(None, "d3ql", ENV_ID, str(tmp_path), config=config, **kwargs)


def test_env_kwargs_from_the_command_line_are_merged_over_the_entrys(tmp_path):
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "--env-kwargs", "t_b:30", "-f",
            str(tmp_path), "--max-slots", "400", "--no-progress", *TINY]  # fmt: skip
    assert cli_main(argv) == 0
    entry = zoo.entry("d3ql", ENV_ID)["env_kwargs"]
    assert entry["random_start"] is True
    assert _config(tmp_path)["env_kwargs"] == {**entry, "t_b": 30}
    model = D3QL.load(next(tmp_path.glob(f"d3ql/{ENV_ID}_1/{ENV_ID}.zip")))
    assert model.decision_format["replay_kwargs"]["config"]["t_b"] == 30
    # config.yml records the budget trained with, not the entry's.
    callbacks = _config(tmp_path)["callback"]
    budget = {"max_slots": 400, "progress": True}  # the entry's other arguments kept
    assert {"sb3_d3ql.common.callbacks.StopTrainingOnSlotBudget": budget} in callbacks


def test_n_alone_is_a_budget_of_model_steps_and_the_bar_counts_them(tmp_path, capsys):
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "-n", "40", *TINY]
    assert cli_main(argv) == 0
    callbacks = _config(tmp_path)["callback"]
    assert not any("StopTrainingOnSlotBudget" in str(c) for c in callbacks)
    model = D3QL.load(next(tmp_path.glob(f"d3ql/{ENV_ID}_1/{ENV_ID}.zip")))
    assert model.num_timesteps == 40
    captured = capsys.readouterr()
    assert "40/40" in captured.err and "model steps (-n)" in captured.out


def test_evaluation_envs_get_the_setting_without_training_only_kwargs(tmp_path):
    manager = _manager(tmp_path, env_kwargs={"t_b": 30})
    hyperparams, saved = manager.read_hyperparameters()
    assert hyperparams["env_kwargs"]["random_start"] is True and saved["env_kwargs"]["t_b"] == 30
    assert manager.eval_env_kwargs == {"t_b": 30, "max_episode_steps": UAV_EVAL_SLOTS}
    # An explicit --eval-env-kwargs is merged over the setting, not in place of it.
    manager = _manager(tmp_path, env_kwargs={"t_b": 30}, eval_env_kwargs={"max_episode_steps": 20})
    manager.read_hyperparameters()
    assert manager.eval_env_kwargs == {"t_b": 30, "max_episode_steps": 20}


def test_a_policy_kwargs_string_may_name_the_packages_features_extractor(tmp_path):
    from sb3_d3ql.common.features import RBFFeaturesExtractor

    kwargs = ("dict(net_arch=[16], activation_fn=nn.Tanh, dueling_aggregation='mean', "
              "features_extractor_class=RBFFeaturesExtractor, "
              "features_extractor_kwargs=dict(n_centers=5))")  # fmt: skip
    path = train_model("d3ql", ENV_ID, seed=0, folder=tmp_path, max_slots=300, progress=False,
                       hyperparams={"policy_kwargs": kwargs, "learning_starts": 20})  # fmt: skip
    q_net = D3QL.load(path).q_net
    assert isinstance(q_net.features_extractor, RBFFeaturesExtractor)
    assert q_net.features_extractor.features_dim == 3 + 3 * 5
    assert q_net.activation_fn is nn.Tanh  # rl-zoo3's own names still resolve
    assert _config(tmp_path)["policy_kwargs"] == kwargs  # config.yml keeps the entry's text
    # from the command line: a -params value quoted twice is such a string too
    folder = tmp_path / "cli"
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(folder), "--max-slots", "300",
            "--no-progress", *TINY, f'policy_kwargs:"{kwargs}"']  # fmt: skip
    assert cli_main(argv) == 0
    model = D3QL.load(next(folder.glob(f"d3ql/{ENV_ID}_1/{ENV_ID}.zip")))
    assert model.q_net.features_extractor.features_dim == 3 + 3 * 5


def test_an_env_kwargs_override_is_merged_too(tmp_path):
    manager = _manager(tmp_path, hyperparams={"env_kwargs": {"random_start": False}},
                       env_kwargs={"t_b": 30})  # fmt: skip
    hyperparams, _ = manager.read_hyperparameters()
    entry = zoo.entry("d3ql", ENV_ID)["env_kwargs"]
    assert hyperparams["env_kwargs"] == {**entry, "random_start": False, "t_b": 30}


def test_a_budget_override_keeps_the_entrys_other_budget_arguments(tmp_path):
    budget = {"sb3_d3ql.common.callbacks.StopTrainingOnSlotBudget": {"max_slots": 10, "verbose": 1}}
    manager = _manager(tmp_path, max_slots=500, hyperparams={"callback": [budget]})
    hyperparams, _ = manager.read_hyperparameters()
    (item,) = hyperparams["callback"]
    assert next(iter(item.values())) == {"max_slots": 500, "verbose": 1}


def test_a_budget_above_the_entrys_raises_n_timesteps_in_proportion(tmp_path):
    entry = zoo.entry("d3ql", ENV_ID)
    steps, budget = float(entry["n_timesteps"]), zoo.slot_budget(entry)
    hyperparams, saved = _manager(tmp_path, max_slots=4 * budget).read_hyperparameters()
    assert hyperparams["n_timesteps"] == saved["n_timesteps"] == pytest.approx(4 * steps)
    # Below the entry's budget, and with explicit model steps, n_timesteps is left alone.
    hyperparams, _ = _manager(tmp_path, max_slots=budget // 2).read_hyperparameters()
    assert hyperparams["n_timesteps"] == steps
    manager = _manager(tmp_path, max_slots=4 * budget, hyperparams={"n_timesteps": 10})
    assert manager.read_hyperparameters()[0]["n_timesteps"] == 10


def test_the_zoo_saves_a_run_where_zoo_run_folder_says(tmp_path):
    hyperparams = {"learning_starts": 20, "buffer_size": 500}
    path = train_model("d3ql", ENV_ID, 0, tmp_path, hyperparams=hyperparams, max_slots=300,
                       save_replay_buffer=True, progress=False)  # fmt: skip
    assert path == zoo.model_file(tmp_path, "d3ql", ENV_ID) and path.is_file()
    assert (zoo.run_folder(tmp_path, "d3ql", ENV_ID) / "replay_buffer.pkl").is_file()


def test_ctrl_c_keeps_the_zoos_partial_model_and_says_so(tmp_path, monkeypatch, capsys):
    from sb3_d3ql.common.callbacks import UAVMetricsCallback

    def ctrl_c(self):
        raise KeyboardInterrupt

    monkeypatch.setattr(UAVMetricsCallback, "_on_step", ctrl_c)
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "--max-slots",
            "5000", "--no-progress", *TINY]  # fmt: skip
    assert cli_main(argv) == 130
    err = capsys.readouterr().err
    assert "interrupted after 1 model steps" in err and "short of the slot budget" not in err
    assert zoo.model_file(tmp_path, "d3ql", ENV_ID).is_file()  # rl-zoo3's partial save


@pytest.mark.parametrize(
    "bad",
    [["-params", "gamma:1.5"], ["-params", "learning_rate:-1"],
     ["--eval-env-kwargs", "max_episode_steps:0"]],
)  # fmt: skip
def test_a_value_the_model_refuses_leaves_no_run_folder_for_enjoy(tmp_path, capsys, bad):
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "--max-slots",
            "300", "--no-progress", *bad]  # fmt: skip
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]  # the message as it is, not its repr
    assert last.startswith("sb3-d3ql train: error: ") and last[23] not in "'\"", last
    assert not list(tmp_path.glob(f"d3ql/{ENV_ID}_*"))
    with pytest.raises(ValueError, match="gamma"):
        train_model("d3ql", ENV_ID, 0, tmp_path, hyperparams={"gamma": 1.5}, progress=False)
    assert not list(tmp_path.glob(f"d3ql/{ENV_ID}_*"))


def test_a_budget_that_n_timesteps_cuts_is_an_error_not_a_finished_run(tmp_path, capsys):
    with pytest.raises(BudgetNotMetError, match="short of the slot budget of 5000"):
        train_model("d3ql", ENV_ID, 0, tmp_path, hyperparams={"n_timesteps": 5,
                    "learning_starts": 10}, max_slots=5_000, progress=False)  # fmt: skip
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path / "cli"),
            "--max-slots", "5000", "--no-progress", *TINY, "n_timesteps:5"]  # fmt: skip
    assert cli_main(argv) == 1
    assert "short of the slot budget of 5000" in capsys.readouterr().err


def test_a_callback_parameter_is_an_override_of_its_callback(tmp_path, capsys):
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "--max-slots", "400",
            "--no-progress", *TINY, "gradient_steps_per_slot:0.5",
            "reward_rate_horizon:3000"]  # fmt: skip
    assert cli_main(argv) == 0
    config = _config(tmp_path)
    callbacks = config["callback"]
    assert {"sb3_d3ql.common.callbacks.GradientStepsPerSlot": {"per_slot": 0.5}} in callbacks
    assert {"sb3_d3ql.common.reward_rate.GreedyRewardRate": {"horizon": 3000}} in callbacks
    assert "gradient_steps_per_slot" not in config and "reward_rate_horizon" not in config
    # An entry without that callback refuses it, in one line, before writing.
    argv = ["train", "--algo", "d3ql", "--env", "CartPole-v1", "-f", str(tmp_path / "cp"),
            "--no-progress", "-params", "gradient_steps_per_slot:0.5"]  # fmt: skip
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "gradient_steps_per_slot sets per_slot of a GradientStepsPerSlot callback" in err[-1]
    assert not (tmp_path / "cp" / "d3ql").exists()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--max-slots", "-5"], "--max-slots must be an integer >= 1"),
        (["--env", "UAVDataColection-v0"], "did you mean 'UAVDataCollection-v0'"),
        (["-params", "learning_rat:0.1"], "no hyperparameter 'learning_rat'; did you mean"),
        (["-optimize", "--n-trials", "0"], "--n-trials must be an integer >= 1"),
        (["-optimize", "--storage", "mysql://u:p@127.0.0.1/db"], "pip install"),
        (["-optimize", "--storage", "sqllite:///x.db"], "not a database URL SQLAlchemy can open"),
        (["-optimize", "--storage", "study.db"], "give the URL sqlite:///study.db"),
        (["-optimize", "--storage", "study"], "nor a journal file ending in .log"),
        (["--env-kwargs", "t_b:-1"], "UAVConfig.t_b must be an integer >= 0"),
        (["-params", "env_kwargs:dict(v_r=0)"], "UAVConfig.v_r must be"),
        (["--env-kwargs", "config:M_T1"], "VALUE must be a Python value (NameError"),
        (["--env-kwargs", "t_b"], "--env-kwargs t_b: each item is NAME:VALUE"),
        (["-params", "gamma:(0.9"], "-params gamma:(0.9: VALUE must be a Python value"),
        (["-f", "/dev/null/logs"], "-f/--log-folder /dev/null/logs: /dev/null is not a folder"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys, flags, message):
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path / "logs"),
            "--no-progress", *flags]  # fmt: skip
    if "--env" in flags:
        argv = argv[:3] + argv[5:]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("sb3-d3ql train: error: ") and message in err[0]
    assert not (tmp_path / "logs" / "d3ql").exists()


def test_an_unreachable_postgresql_is_one_line(tmp_path, capsys):
    pytest.importorskip("psycopg2")
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "-optimize",
            "--n-trials", "1", "--storage", "postgresql://u:pw@127.0.0.1:9/optuna",
            "--no-progress", "--no-optim-plots"]  # fmt: skip
    assert cli_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot open the storage postgresql+psycopg2://u:***@" in err[0]


def test_optimizing_without_plotly_says_the_plots_are_skipped(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "plotly" else real(n, *a)
    )
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "-optimize",
            "--n-trials", "1", "--storage", "postgresql://u:pw@127.0.0.1:9/optuna"]  # fmt: skip
    assert cli_main(argv) == 2
    assert "plotly is not installed" in capsys.readouterr().err
    assert cli_main([*argv, "--no-optim-plots"]) == 2
    assert "plotly" not in capsys.readouterr().err


def test_a_bare_postgresql_url_uses_the_installed_driver(monkeypatch):
    from sb3_d3ql.zoo import tuning

    installed = {"psycopg2"}
    monkeypatch.setattr(tuning, "_installed", lambda module: module in installed)
    assert tuning.normalize_url("postgresql://u@h/db") == "postgresql+psycopg2://u@h/db"
    assert tuning.normalize_url("postgres://u@h/db") == "postgresql+psycopg2://u@h/db"
    assert tuning.normalize_url("postgresql+psycopg2://u@h/db") == "postgresql+psycopg2://u@h/db"
    assert tuning.normalize_url("sqlite:///x.db") == "sqlite:///x.db"
    installed.add("psycopg")
    assert tuning.normalize_url("postgresql://u@h/db") == "postgresql://u@h/db"
    installed.clear()
    with pytest.raises(ValueError, match="needs the Python module 'psycopg'"):
        tuning.check_storage_url("postgresql://u@h/db")


def test_train_model_refuses_an_unknown_env_before_writing(tmp_path):
    with pytest.raises(ValueError, match="env_id 'Nope-v0' is not a registered Gymnasium id"):
        train_model("d3ql", "Nope-v0", 0, tmp_path)
    assert not any(tmp_path.iterdir())
    assert envs.DECISION_ENV_ID  # the decision-level id is registered on import


@pytest.mark.parametrize("command", ["reproduce", "transfer"])
def test_an_output_folder_that_cannot_be_written_is_one_line(tmp_path, capsys, command):
    (tmp_path / "file").write_text("")
    name = ["E"] if command == "reproduce" else ["--scenario", "1"]
    with pytest.raises(SystemExit) as exit_:
        cli_main([command, *name, "--out", str(tmp_path / "file" / "out"), "--no-progress"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "--out" in err[-1] and "cannot write there" in err[-1]
    with pytest.raises(SystemExit):
        cli_main([command, *name, "--out", str(tmp_path / "out"), "--storage",
                  f"sqlite:///{tmp_path}/missing/grid.db", "--no-progress"])  # fmt: skip
    assert "the folder" in capsys.readouterr().err and not (tmp_path / "out" / "runs").exists()
    for storage, message in (
        ("sqllite:///g.db", "SQLAlchemy can open"),
        ("g.db", "sqlite:///g.db"),
    ):
        with pytest.raises(SystemExit) as exit_:
            cli_main([command, *name, "--out", str(tmp_path / "out"), "--storage", storage,
                      "--no-progress"])  # fmt: skip
        assert exit_.value.code == 2 and message in capsys.readouterr().err


def test_enjoy_answers_in_one_line(tmp_path, capsys):
    base = ["enjoy", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path)]
    assert cli_main([*base, "--no-render"]) == 2
    assert "folder was not found" in capsys.readouterr().err
    if __import__("importlib").util.find_spec("pygame") is None:
        assert cli_main(base) == 2
        assert "pass --no-render" in capsys.readouterr().err


def test_enjoy_without_a_trained_model_answers_in_one_line(tmp_path, capsys):
    (tmp_path / "d3ql").mkdir()
    argv = ["enjoy", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "--no-render"]
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert "No model found for d3ql" in err and "Traceback" not in err


def _study(tmp_path, kind="sqlite"):
    """A study ``s`` (SQLite, or a ``.log`` journal file for ``kind="journal"``) of two trials
    sampled by the zoo's D3QL sampler: its ``--storage`` and their kwargs."""
    import optuna
    from optuna.storages.journal import JournalFileBackend, JournalStorage

    from sb3_d3ql.zoo import tuning

    if kind == "journal":
        url = str(tmp_path / "study.log")
        storage = JournalStorage(JournalFileBackend(url))
    else:
        url = storage = f"sqlite:///{tmp_path}/study.db"
    sampler = optuna.samplers.RandomSampler(seed=0)
    study = optuna.create_study(study_name="s", storage=storage, sampler=sampler)
    sampled = []
    for _ in range(2):
        trial = study.ask()
        sampled.append(tuning.sample_d3ql_params(trial, 0, 1, {}))
        study.tell(trial, 0.0)
    return url, sampled


@pytest.mark.parametrize(("trial_id", "kind"), [(0, "sqlite"), (1, "sqlite"), (1, "journal")])
def test_trial_id_applies_that_trial_including_trial_0(tmp_path, trial_id, kind):
    url, sampled = _study(tmp_path, kind)
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "-n", "30",
            "--storage", url, "--study-name", "s", "--trial-id", str(trial_id), "--no-progress",
            *TINY]  # fmt: skip
    assert cli_main(argv) == 0
    config = _config(tmp_path)
    assert sampled[0]["gamma"] != sampled[1]["gamma"]
    assert config["gamma"] == pytest.approx(sampled[trial_id]["gamma"])
    assert config["batch_size"] == sampled[trial_id]["batch_size"]
    assert config["learning_starts"] == 20  # -params still override the trial
    # A trial that records no entry policy_kwargs (sampled outside -optimize) replaces the
    # entry's, as in rl-zoo3.
    assert config["policy_kwargs"] == sampled[trial_id]["policy_kwargs"]


@pytest.mark.parametrize(
    ("storage", "message"),
    [
        ("missing.log", "missing.log: no such journal file"),
        ("sqlite:///{tmp}/missing.db", "no such database file"),
        ("postgresql+psycopg2://user:secret@127.0.0.1:1/db", "user:***@127.0.0.1:1"),
    ],
)
def test_a_trial_id_storage_that_is_not_there_is_one_line_and_not_created(
    tmp_path, capsys, storage, message
):
    storage = storage.replace("{tmp}", str(tmp_path))
    before = set(tmp_path.iterdir())
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path / "logs"), "-n", "30",
            "--storage", storage, "--study-name", "s", "--trial-id", "0"]  # fmt: skip
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "secret" not in err and len(err.splitlines()) == 1
    assert set(tmp_path.iterdir()) == before  # no database, no log folder


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--trial-id", "0"], "--trial-id needs --storage and --study-name"),
        (["--trial-id", "2", "--study-name", "s"], "trial number of study 's' (0..1), got 2"),
        (["--trial-id", "0", "--study-name", "other"], "--study-name 'other' is not a study"),
    ],
)  # fmt: skip
def test_a_trial_id_that_cannot_be_read_is_one_line(tmp_path, capsys, flags, message):
    url, _ = _study(tmp_path)
    storage = ["--storage", url] if "--study-name" in flags else []
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path / "logs"), "-n", "30",
            *storage, *flags]  # fmt: skip
    assert cli_main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_the_help_lists_the_projects_own_train_options(capsys):
    with pytest.raises(SystemExit) as exit_:
        cli_main(["train", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    own = out.split("Options of sb3-d3ql train", 1)[1].split("usage: sb3-d3ql train [-h]", 1)[0]
    for flag in ("--max-slots", "--no-progress", "--heartbeat-interval", "--grace-period",
                 "--max-retry"):  # fmt: skip
        assert f"  {flag}" in own, flag
    assert "--algo" in out.split("usage: sb3-d3ql train [-h]", 1)[1]  # then the zoo's own


@pytest.mark.parametrize("interrupt", [True, False])
def test_an_interruption_is_told_apart_from_the_end_with_no_other_callback(
    tmp_path, monkeypatch, interrupt
):
    """rl-zoo3's ``learn`` calls its first callback's ``on_training_end`` once more, in a
    finally: with no callback of the entry's, that must not pass for the training's end."""
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", "CartPole-v1", learning_starts=0, train_freq=1)
    if interrupt:

        def ctrl_c(*args, **kwargs):
            raise KeyboardInterrupt

        monkeypatch.setattr(model, "train", ctrl_c)
    manager = _manager(tmp_path)
    manager.callbacks, manager.n_timesteps, manager.log_interval = [], 20, -1
    manager.learn(model)
    assert manager.interrupted is interrupt and manager.callbacks == []


def test_a_missing_transfer_source_is_one_line_and_leaves_no_run_folder(tmp_path, capsys):
    entries = yaml.safe_load((zoo.config_dir() / "d3ql.yml").read_text())
    target = dict(entries[ENV_ID])
    missing = tmp_path / "missing.zip"
    target["callback"] = [{"sb3_d3ql.TransferCallback": {"source": str(missing), "mode": "policy"}}]
    conf = tmp_path / "tl.yml"
    conf.write_text(yaml.safe_dump({ENV_ID: target}))
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path / "logs"),
            "--conf-file", str(conf), "--max-slots", "300", "--no-progress"]  # fmt: skip
    assert cli_main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and str(missing) in err.strip().splitlines()[-1]
    assert not list((tmp_path / "logs").glob(f"d3ql/{ENV_ID}_*"))


def test_flags_rl_zoo3_would_answer_with_a_traceback_are_one_line_errors(
    tmp_path, capsys, monkeypatch
):
    from rl_zoo3.hyperparams_opt import HYPERPARAMS_SAMPLER

    base = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path / "logs")]
    assert cli_main([*base, "-i", str(tmp_path / "none.zip")]) == 2
    assert "-i/--trained-agent " in capsys.readouterr().err
    notes = tmp_path / "notes.log"
    notes.write_text("my notes\n")
    assert cli_main([*base, "-optimize", "--storage", str(notes), "--n-trials", "1"]) == 2
    assert "not an Optuna journal (line 1" in capsys.readouterr().err
    assert notes.read_text() == "my notes\n"  # left as it was
    zoo.register()
    monkeypatch.setattr(zoo, "register", lambda: None)  # (it would register the sampler again)
    monkeypatch.delitem(HYPERPARAMS_SAMPLER, "d3ql")
    assert cli_main([*base, "-optimize", "--n-trials", "1"]) == 2
    assert "--algo d3ql has no hyperparameter sampler" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_a_trial_whose_n_timesteps_ends_before_its_slot_budget_is_pruned(tmp_path):
    import optuna

    journal = tmp_path / "study.log"
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path / "logs"),
            "-optimize", "--storage", str(journal), "--study-name", "s", "--n-trials", "1",
            "-n", "30", "--max-slots", "3000", "--n-evaluations", "1", "--no-optim-plots",
            "--no-progress", "--seed", "0"]  # fmt: skip
    cli_main(argv)
    (trial,) = optuna.load_study(study_name="s", storage=tuning.journal_storage(journal)).trials
    assert trial.state == optuna.trial.TrialState.PRUNED  # not COMPLETE with value -inf


def test_a_trial_id_of_a_study_of_another_algorithm_says_so(tmp_path, capsys):
    import optuna

    url, _ = _study(tmp_path)  # D3QL trials
    study = optuna.load_study(study_name="s", storage=url)
    study.set_user_attr("command", f"python sb3-d3ql train --algo d3ql --env {ENV_ID} -optimize")
    argv = ["train", "--algo", "qlearning", "--env", ENV_ID, "-f", str(tmp_path / "logs"),
            "-n", "30", "--storage", url, "--study-name", "s", "--trial-id", "0"]  # fmt: skip
    assert cli_main(argv) == 2
    assert "study 's' was run with --algo d3ql (its trials hold d3ql's" in capsys.readouterr().err
    assert not (tmp_path / "logs").exists()


def test_a_study_whose_every_trial_was_pruned_says_so(tmp_path, capsys):
    # -n 100 decisions end each trial far short of its 1.5e5-slot budget: pruned, none complete
    argv = ["train", "--algo", "d3ql", "--env", ENV_ID, "-f", str(tmp_path), "-optimize",
            "--n-trials", "1", "-n", "100", "--no-progress", "--no-optim-plots"]  # fmt: skip
    assert cli_main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("sb3-d3ql train: error: -optimize: no trial completed")
