"""docs/adding-an-algorithm.md, followed with a toy algorithm: a module, its YAML and one line
in ``ZOO_ALGOS`` make it train through ``sb3-d3ql train`` and run in the reproduce grid."""

from __future__ import annotations

import shutil
import sys
import textwrap

import pytest

from sb3_d3ql import zoo
from sb3_d3ql.cli import main as cli_main
from sb3_d3ql.experiments import runners
from sb3_d3ql.experiments.runners import RunContext, RunSpec, execute

TOY = '''
from stable_baselines3 import DQN


class Toy(DQN):
    """A toy algorithm: SB3's DQN under another name."""
'''

YAML = """
# Toy entry (tests only).
UAVDataCollection-v0:
  env_wrapper: sb3_d3ql.zoo.PerSlotEpisodeStatistics
  n_timesteps: 300
  policy: MlpPolicy
  learning_starts: 50
  buffer_size: 1000
"""


@pytest.fixture
def toy(tmp_path, monkeypatch):
    # 1. the folder (here a module on sys.path)
    (tmp_path / "toy_algo.py").write_text(textwrap.dedent(TOY))
    monkeypatch.syspath_prepend(str(tmp_path))
    # 2. the hyperparameters, next to the shipped ones
    configs = tmp_path / "configs"
    shutil.copytree(zoo.config_dir(), configs)
    (configs / "toy.yml").write_text(YAML)
    monkeypatch.setenv(zoo.CONFIG_DIR_ENV, str(configs))
    # 3. the line
    monkeypatch.setitem(zoo.ZOO_ALGOS, "toy", zoo.ZooAlgorithm("toy_algo:Toy"))
    yield tmp_path
    sys.modules.pop("toy_algo", None)
    from rl_zoo3.utils import ALGOS

    ALGOS.pop("toy", None)


def test_a_toy_algorithm_trains_with_sb3_d3ql_train(toy):
    argv = ["train", "--algo", "toy", "--env", "UAVDataCollection-v0", "-f", str(toy / "logs"),
            "--no-progress"]  # fmt: skip
    assert cli_main(argv) == 0
    assert (toy / "logs" / "toy" / "UAVDataCollection-v0_1" / "UAVDataCollection-v0.zip").is_file()


def test_a_toy_algorithm_runs_in_the_grid_under_its_zoo_name(toy):
    assert "toy" in runners.algorithm_names()
    spec = RunSpec("convergence", "toy", 0, budget=300, eval_slots=200)
    record = execute(spec, RunContext(toy / "models"))
    assert record["algorithm"] == "toy" and record["zoo_algo"] == "toy"
    assert record["model_steps"] == 300 and record["training_slots"] == 300
    assert any(part.startswith("zoo") for part in spec.key.split("|"))  # keyed by its entry


def test_the_documented_reproduce_command_schedules_the_new_algorithm(toy):
    from sb3_d3ql.experiments.presets import get_preset
    from sb3_d3ql.experiments.reproduce import build_grid

    quick = get_preset("quick")
    grid = build_grid("convergence", quick, ["toy"])
    assert [s.algorithm for s in grid] == ["toy"] * len(quick.seeds)
    assert {s.budget for s in grid} == {quick.train_steps}
    sweep = build_grid("t_b", quick, ["toy", "lowest"])
    assert {s.algorithm for s in sweep} == {"toy", "lowest"}
    assert len([s for s in sweep if s.algorithm == "toy"]) == len(quick.sweeps["t_b"]) * len(
        quick.sweep_seed_list
    )
    assert "toy" not in {s.algorithm for s in build_grid("convergence", quick)}  # only if named


def test_a_new_algorithm_of_a_sweep_has_rows_in_every_table_of_the_sweep(tmp_path):
    import json
    import pathlib

    from sb3_d3ql.experiments.reproduce import write_outputs

    runs = pathlib.Path(__file__).resolve().parents[1] / "docs/results/full/runs"
    records = [json.loads(f.read_text()) for f in sorted(runs.glob("*.json"))]
    records = [r for r in records if r.get("experiment") == "t_b" and r["algorithm"] != "d3ql_tl"]
    toy = [{**r, "algorithm": "toy", "key": r["key"] + "|toy"} for r in records
           if r["algorithm"] == "d3ql"]  # fmt: skip
    assert toy
    write_outputs("t_b", records + toy, tmp_path)
    text = (tmp_path / "t_b.md").read_text()
    for title in ("## Ratio to the exact optimum", "## From the first setting to the last",
                  "## Per setting", "## Every learner run"):  # fmt: skip
        section = text.split(title, 1)[1].split("\n## ", 1)[0]
        assert "toy" in section, title


def test_without_its_line_the_algorithm_is_unknown(toy, monkeypatch):
    monkeypatch.delitem(zoo.ZOO_ALGOS, "toy")
    with pytest.raises(ValueError, match="unknown algorithm 'toy'"):
        runners.get_algorithm("toy")
