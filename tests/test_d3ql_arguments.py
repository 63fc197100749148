"""D3QL's range checks of SB3's arguments: each bad value refused before anything is built
(``ValueError`` naming it), the edge values and every shipped zoo entry still accepted, and
``D3QL.load`` unaffected."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import yaml
from stable_baselines3 import DQN
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

from sb3_d3ql import D3QL, zoo

ROOT = Path(__file__).resolve().parents[1]
#: Every folder of rl-zoo3 entries the project ships (the repository's and the results').
CONFIG_DIRS = ("zoo_configs", "docs/results/zoo_configs", "docs/results/full/zoo_configs")
#: Small enough that a construction costs little.
CHEAP = dict(buffer_size=100, learning_starts=0, policy_kwargs=dict(net_arch=[8]), device="cpu")


def build(**kwargs) -> D3QL:
    return D3QL("MlpPolicy", gym.make("CartPole-v1"), **{**CHEAP, **kwargs})


BAD = [
    ("learning_rate", -1e-3),
    ("learning_rate", float("nan")),
    ("learning_rate", float("inf")),
    ("learning_rate", "1e-3"),
    ("learning_rate", None),
    ("buffer_size", 0),
    ("buffer_size", -5),
    ("buffer_size", 100.0),
    ("buffer_size", True),
    ("learning_starts", -1),
    ("learning_starts", "10"),
    ("batch_size", 0),
    ("batch_size", -1),
    ("batch_size", 32.0),
    ("tau", 0.0),
    ("tau", -0.1),
    ("tau", 1.5),
    ("gamma", -0.5),
    ("gamma", 1.5),
    ("gamma", None),
    ("gamma", "0.99"),
    ("exploration_fraction", -0.1),
    ("exploration_fraction", 1.5),
    ("exploration_initial_eps", -0.1),
    ("exploration_initial_eps", 1.1),
    ("exploration_final_eps", -0.01),
    ("exploration_final_eps", 1.5),
    ("target_update_interval", 0),
    ("target_update_interval", -10),
    ("n_steps", 0),
    ("n_steps", 2.0),
    ("gradient_steps", -2),
    ("gradient_steps", 1.5),
    ("gradient_steps", None),
    ("train_freq", 0),
    ("train_freq", -1),
    ("train_freq", 4.0),
    ("train_freq", np.int64(4)),  # SB3 wants an int
    ("train_freq", True),
    ("train_freq", (0, "step")),
    ("train_freq", (1.5, "episode")),
    ("train_freq", (4, "epoch")),
    ("train_freq", (4,)),
    ("train_freq", (4, "step", 1)),
    ("train_freq", [4, "step"]),
    ("max_grad_norm", 0),
    ("max_grad_norm", -1.0),
]


@pytest.mark.parametrize(("name", "value"), BAD, ids=[f"{n}={v!r}" for n, v in BAD])
def test_a_bad_value_is_refused_naming_it_before_anything_is_built(name, value, monkeypatch):
    def built(*args, **kwargs):
        raise AssertionError("DQN.__init__ ran: the value was not checked first")

    monkeypatch.setattr(DQN, "__init__", built)
    with pytest.raises(ValueError, match=name) as error:
        build(**{name: value})
    assert repr(value) in str(error.value)  # the value received


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(batch_size=0), "batch_size must be an integer >= 1, got 0"),
        (dict(gamma=1.5), r"gamma must be a number in \[0, 1\], got 1.5"),
        (dict(tau=0.0), r"tau must be a number in \(0, 1\], got 0.0"),
        (dict(max_grad_norm=0), "max_grad_norm must be a number > 0, got 0"),
        (dict(exploration_fraction=2), r"exploration_fraction must be a number in \[0, 1\], got 2"),
        (dict(gradient_steps=-2), r"gradient_steps must be an integer >= 0, or -1 .*, got -2"),
        (dict(train_freq=0), r'train_freq must be a Python int >= 1 or a \(frequency >= 1, "step"'),
        # the checks of D3QL's own options keep their messages
        (dict(al_alpha=1.0), r"al_alpha must be a number in \[0, 1\), got 1.0"),
        (dict(centering_step_size=2), r"centering_step_size must be a number in \[0, 1\], got 2"),
        (dict(gamma=1.0, reward_centering=True), "reward_centering needs gamma < 1"),
    ],
)
def test_the_message_names_the_accepted_range_and_the_value(kwargs, message):
    with pytest.raises(ValueError, match=message):
        build(**kwargs)


EDGES = [
    dict(gamma=1.0),
    dict(gamma=0.999, reward_centering=True),
    dict(tau=1.0),
    dict(tau=1e-3),
    dict(exploration_fraction=0),
    dict(exploration_fraction=1.0),
    dict(exploration_initial_eps=0.0, exploration_final_eps=1.0),
    dict(gradient_steps=-1),
    dict(gradient_steps=0),  # SB3: no gradient step (collect only)
    dict(train_freq=(1, "episode")),
    dict(train_freq=(3, "step")),
    dict(train_freq=TrainFreq(2, TrainFrequencyUnit.EPISODE)),
    dict(batch_size=np.int64(8), buffer_size=np.int64(50), n_steps=np.int32(2)),
    dict(learning_rate=0.0),  # frozen networks (used by the test suite)
    dict(gamma=0.0),  # myopic, as SB3 allows
    dict(learning_rate=lambda progress: 1e-3 * progress),
    dict(learning_starts=0, buffer_size=1, batch_size=1, target_update_interval=1),
    dict(learning_starts=1000.0, target_update_interval=500.0),  # floats work in SB3
    dict(n_steps=3),
    dict(max_grad_norm=float("inf")),
]


def _edge_id(kwargs: dict) -> str:
    # Stable across processes (pytest-xdist compares the ids): no object addresses.
    return ", ".join(f"{k}={'<schedule>' if callable(v) else v!r}" for k, v in kwargs.items())


@pytest.mark.parametrize("kwargs", EDGES, ids=[_edge_id(k) for k in EDGES])
def test_the_edge_values_construct(kwargs):
    model = build(**kwargs)
    assert isinstance(model, D3QL)


def test_a_one_step_model_learns_at_the_edges():
    """gradient_steps=-1 with episodic training, gamma=1 and tau=1 run through learn()."""
    model = build(gamma=1.0, tau=1.0, gradient_steps=-1, train_freq=(1, "episode"), batch_size=4)
    model.learn(30)
    assert model._n_updates > 0


def _d3ql_entries():
    for folder in CONFIG_DIRS:
        path = ROOT / folder / "d3ql.yml"
        for env_id in yaml.safe_load(path.read_text()):
            yield pytest.param(path, env_id, id=f"{folder}:{env_id}")


@pytest.mark.parametrize(("path", "env_id"), list(_d3ql_entries()))
def test_every_shipped_d3ql_entry_still_constructs(path, env_id, tmp_path):
    """Each entry read and preprocessed by the project's zoo manager, then built as it stands
    (its own buffer_size and train_freq, on its own env wrappers)."""
    from sb3_d3ql.zoo.train import ExperimentManager

    zoo.register()
    manager = ExperimentManager(
        None,  # type: ignore[arg-type]
        "d3ql",
        env_id,
        str(tmp_path),
        config=str(path),
        n_timesteps=10,
    )
    hyperparams, _ = manager.read_hyperparameters()
    hyperparams, wrapper, _, _ = manager._preprocess_hyperparams(hyperparams)
    env = gym.make(env_id)
    model = D3QL(env=wrapper(env) if wrapper else env, device="cpu", **hyperparams)
    assert model.gamma == hyperparams["gamma"]


def test_load_still_works(tmp_path):
    """SB3's load builds the model with the defaults (``_init_setup_model=False``) and then
    restores the saved values, edge ones included."""
    model = build(gamma=1.0, tau=0.5, gradient_steps=-1, train_freq=(2, "episode"))
    model.save(tmp_path / "model")
    loaded = D3QL.load(tmp_path / "model", env=gym.make("CartPole-v1"), device="cpu")
    assert (loaded.gamma, loaded.tau, loaded.gradient_steps) == (1.0, 0.5, -1)
    assert loaded.train_freq == TrainFreq(2, TrainFrequencyUnit.EPISODE)
    assert D3QL.load(tmp_path / "model.zip", device="cpu").batch_size == model.batch_size
