"""Bad command-line input ends with argparse's one-line error (exit code 2, naming the flag and
the accepted range) before any expensive work: the expensive functions are patched to fail."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from envs import solver
from envs.wrappers import make_decision_env
from sb3_d3ql.cli import main
from sb3_d3ql.d3ql import D3QL
from sb3_d3ql.experiments import compare, runners


class Reached(Exception):
    """Raised by a patched expensive function: validation let the input through."""


def _reached(*args: object, **kwargs: object) -> None:
    raise Reached


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every run of ``evaluate`` (solves, training), ``baselines`` (evaluation) and ``solve``
    raises."""
    monkeypatch.setattr(runners, "execute", _reached)
    monkeypatch.setattr(compare, "evaluate", _reached)
    monkeypatch.setattr(D3QL, "load", _reached)
    monkeypatch.setattr(solver, "solve", _reached)


def refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The stderr of ``sb3-d3ql ARGV``, which must exit with code 2."""
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    return capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["evaluate", "--seed", "-1"], "--seed: must be an integer in [0, 4294967295], got -1"),
        (["evaluate", "--seed", str(2**32)], "--seed: must be an integer in [0, 4294967295]"),
        (["evaluate", "--seed", "x"], "--seed: must be an integer in [0, 4294967295], got 'x'"),
        (["evaluate", "--n-slots", "0"], "--n-slots: must be an integer >= 1, got 0"),
        (["evaluate", "--quick", "--n-slots", "-5"], "--n-slots: must be an integer >= 1"),
        (["evaluate", "--budget", "0"], "--budget: must be an integer >= 1, got 0"),
        (["evaluate", "--quick", "--budget", "0"], "--budget: must be an integer >= 1, got 0"),
        (["baselines", "--n-slots", "0"], "--n-slots: must be an integer >= 1, got 0"),
        (["baselines", "--seed", "-1"], "--seed: must be an integer in [0, 4294967295], got -1"),
        (["solve", "--evaluate-slots", "-3"], "--evaluate-slots: must be an integer >= 0, got -3"),
        (["reproduce", "E", "--train-steps", "0"], "--train-steps: must be an integer >= 1, got 0"),
        (["reproduce", "E", "--sweep-train-steps", "0"], "--sweep-train-steps: must be an int"),
        (["reproduce", "E", "--transfer-train-steps", "0"], "--transfer-train-steps: must be"),
        (["reproduce", "E", "--eval-slots", "0"], "--eval-slots: must be an integer >= 1, got 0"),
        (["reproduce", "E", "--curve-eval-slots", "0"], "--curve-eval-slots: must be an integ"),
        (["reproduce", "E", "--seeds", "-1"], "--seeds: must be an integer in [0, 4294967295]"),
        (["transfer", "--seeds", "-1"], "--seeds: must be an integer in [0, 4294967295], got -1"),
    ],
)
@pytest.mark.usefixtures("no_work")
def test_a_number_out_of_range_is_a_parser_error(argv, expected, capsys):
    err = refused(argv, capsys)
    assert f"sb3-d3ql {argv[0]}: error: argument {expected}" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("command", [["reproduce", "convergence"], ["transfer", "--scenario", "1"]])
@pytest.mark.usefixtures("no_work")
def test_a_seed_given_twice_is_a_parser_error(command, capsys, tmp_path):
    err = refused([*command, "--seeds", "3", "1", "3", "--out", str(tmp_path)], capsys)
    assert "error: --seeds: each seed once, got 3 1 3 (3 repeated)" in err
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "argv", [["reproduce", "convergence", "--report-only"], ["transfer"], ["evaluate", "--quick"]]
)
@pytest.mark.usefixtures("no_work")
def test_a_zoo_config_folder_that_does_not_exist_is_a_parser_error(
    argv, capsys, monkeypatch, tmp_path
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("SB3_D3QL_ZOO_CONFIGS", "docs/results/full/zoo_configs")
    err = refused(argv, capsys)
    assert (
        "error: SB3_D3QL_ZOO_CONFIGS=docs/results/full/zoo_configs: no such folder "
        f"(relative to {tmp_path})" in err
    )
    assert "Traceback" not in err


@pytest.mark.usefixtures("no_work")
def test_a_log_folder_below_a_file_is_a_parser_error(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    err = refused(["evaluate", "--log-folder", str(tmp_path / "file" / "logs")], capsys)
    assert (
        f"error: --log-folder {tmp_path / 'file' / 'logs'}: {tmp_path / 'file'} is not a folder"
        in err
    )


@pytest.mark.usefixtures("no_work")
def test_the_bounds_themselves_are_accepted():
    for argv in (
        ["evaluate", "--seed", str(2**32 - 1), "--n-slots", "1", "--budget", "1"],
        ["baselines", "--seed", "0", "--n-slots", "1"],
    ):
        with pytest.raises(Reached):
            main(argv)


@pytest.mark.usefixtures("no_work")
def test_a_missing_d3ql_model_is_a_parser_error(tmp_path, capsys):
    missing = tmp_path / "nonexistent.zip"
    err = refused(["evaluate", "--d3ql-model", str(missing)], capsys)
    assert f"error: --d3ql-model {missing}: no such file (nor {missing}.zip)" in err
    err = refused(["evaluate", "--d3ql-model", str(tmp_path)], capsys)  # a folder
    assert "error: --d3ql-model" in err


def test_a_file_that_is_not_a_d3ql_model_is_a_parser_error(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(runners, "execute", _reached)
    monkeypatch.setattr(compare, "evaluate", _reached)
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"not a zip")
    err = refused(["evaluate", "--d3ql-model", str(junk)], capsys)
    assert f"error: --d3ql-model {junk}: not a model saved by D3QL" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("zoo_folder", [False, True])
@pytest.mark.parametrize("given", ["m.zip", "m"])
def test_a_d3ql_model_is_found_with_or_without_its_zip_suffix(
    tmp_path: Path, given: str, zoo_folder: bool, monkeypatch: pytest.MonkeyPatch
):
    loaded = []

    def load(path: object, **kwargs: object) -> None:
        loaded.append(Path(str(path)))
        raise Reached

    monkeypatch.setattr(D3QL, "load", load)
    monkeypatch.setattr(solver, "solve", _reached)
    (tmp_path / "m.zip").write_bytes(b"")
    if zoo_folder:  # rl-zoo3 saves a folder of the same name beside the model
        (tmp_path / "m").mkdir()
    with pytest.raises(Reached):  # got to D3QL.load, before any solve
        main(["evaluate", "--d3ql-model", str(tmp_path / given)])
    assert loaded == [tmp_path / "m.zip"]


@pytest.mark.parametrize("offset", ["a", None, True, float("nan"), float("inf")])
def test_a_reward_offset_that_is_not_a_finite_number_is_refused(offset):
    with pytest.raises(ValueError, match="reward_offset must be a finite number"):
        make_decision_env(reward_offset=offset)


def test_python_dash_m_runs_the_cli():
    root = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-m", "sb3_d3ql", "--help"],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: sb3-d3ql COMMAND")


def test_a_d3ql_model_of_another_action_layout_is_a_parser_error(tmp_path, capsys, monkeypatch):
    import gymnasium as gym

    import envs

    monkeypatch.setattr(runners, "execute", _reached)
    monkeypatch.setattr(compare, "evaluate", _reached)
    nora = D3QL("MlpPolicy", envs.UAVDataCollectionEnv("M_S", allow_return=False))
    nora.save(tmp_path / "nora.zip")
    err = refused(["evaluate", "--d3ql-model", str(tmp_path / "nora.zip")], capsys)
    assert "its action_space is Discrete(3), this env's Discrete(4)" in err
    D3QL("MlpPolicy", gym.make("CartPole-v1")).save(tmp_path / "cartpole.zip")
    err = refused(["evaluate", "--d3ql-model", str(tmp_path / "cartpole.zip")], capsys)
    assert "its observation_space is Box" in err and "Traceback" not in err


@pytest.mark.parametrize(("extra", "n_slots"), [((), 5_000), (("--n-slots", "20000"), 20_000)])
def test_quick_caps_only_the_evaluation_slots_not_given(monkeypatch, extra, n_slots):
    asked = []

    def execute(spec, context):
        asked.append(spec.eval_slots)
        raise Reached

    monkeypatch.setattr(runners, "execute", execute)
    with pytest.raises(Reached):
        main(["evaluate", "--quick", *extra])
    assert asked == [n_slots]


@pytest.mark.parametrize(("command", "resumes"), [("solve", False), ("reproduce", True)])
def test_ctrl_c_ends_a_command_with_one_line_and_exit_code_130(
    command, resumes, capsys, monkeypatch
):
    import importlib

    from sb3_d3ql.cli import COMMANDS

    def ctrl_c(argv):
        raise KeyboardInterrupt

    module, func = COMMANDS[command][0].split(":")
    monkeypatch.setattr(importlib.import_module(module), func, ctrl_c)
    assert main([command]) == 130
    err = capsys.readouterr().err
    assert (
        err.startswith(f"sb3-d3ql {command}: interrupted (Ctrl-C)") and len(err.splitlines()) == 1
    )
    assert ("the same command resumes" in err) is resumes


def test_a_scenario_name_is_case_insensitive_as_in_uavconfig(capsys):
    from sb3_d3ql.cli import main as cli

    assert cli(["baselines", "--scenario", "m_t1", "--n-slots", "200"]) == 0
    assert "| lowest speed |" in capsys.readouterr().out


def test_help_into_a_pipe_whose_reader_is_gone_ends_quietly():
    # `sb3-d3ql train --help | head -1`: the help is plain text, and a closed pipe no traceback
    import os

    command = [sys.executable, "-m", "sb3_d3ql", "train", "--help"]
    shown = subprocess.run(command, capture_output=True, text=True, check=True).stdout
    assert shown.startswith("sb3-d3ql train: rl-zoo3's own train script")
    assert "``" not in shown and ":func:" not in shown
    read, write = os.pipe()
    os.close(read)  # the reader is gone before the first write
    try:
        done = subprocess.run(command, stdout=write, stderr=subprocess.PIPE, text=True)
    finally:
        os.close(write)
    assert done.returncode == 1
    assert "Traceback" not in done.stderr and "BrokenPipeError" not in done.stderr
