"""TransferCallback, the experience loader/export and the selectors (D3QL-TL, paper Alg. 3)."""

from __future__ import annotations

import hashlib

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env

import envs
from sb3_d3ql import (
    D3QL,
    Experiences,
    NearStationSelector,
    PredicateSelector,
    TransferCallback,
    export_experiences,
    load_experiences,
)
from sb3_d3ql.transfer import select_experiences

ALGOS = [DQN, D3QL]
SMALL = {"net_arch": [16, 16]}


def _env(scenario: str = "M_S", **overrides) -> gym.Env:
    env = envs.UAVDataCollectionEnv(scenario, **overrides)
    return gym.wrappers.TimeLimit(env, 200)


def _model(algo, scenario="M_S", seed=0, learning_starts=1, env_kwargs=None, **kwargs):
    """``learn(1)``: one step, no gradient step (``train_freq=1``, ``learning_starts=1``)."""
    kwargs = {"policy_kwargs": SMALL, "buffer_size": 2_000, "train_freq": 1, **kwargs}
    env = _env(scenario, **(env_kwargs or {}))
    return algo("MlpPolicy", env, learning_starts=learning_starts, seed=seed, **kwargs)


@pytest.fixture(scope="module", params=ALGOS, ids=lambda a: a.__name__)
def source(request):
    """A source trained briefly on M_S (its buffer holds 600 transitions, timeouts included)."""
    model = _model(request.param, learning_starts=500, train_freq=4)
    model.learn(600)
    return model


def _sha(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _q_values(model, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    with th.no_grad():
        o = th.as_tensor(obs)
        return model.q_net(o).numpy(), model.q_net_target(o).numpy()


def _random_obs(n=64, seed=0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n, 3)).astype(np.float32)


class _FirstGradientStep(BaseCallback):
    """Records Q-values at training start, i.e. before any gradient step."""

    def __init__(self, obs):
        super().__init__()
        self.obs, self.q = obs, None

    def _on_training_start(self):
        self.q = _q_values(self.model, self.obs)

    def _on_step(self):
        return True


# ----------------------------------------------------------------------------- policy transfer
@pytest.mark.parametrize("as_file", [False, True], ids=["live", "zip"])
def test_policy_transfer_copies_q_network_into_online_and_target(source, tmp_path, as_file):
    src = source
    if as_file:
        src = tmp_path / "source.zip"
        source.save(src)
        digest = _sha(src)
    target = _model(type(source), "M_T1", seed=123)
    obs = _random_obs()
    before, _ = _q_values(target, obs)
    expected, _ = _q_values(source, obs)
    assert not np.allclose(before, expected)  # different initialisations
    probe = _FirstGradientStep(obs)
    target.learn(1, callback=[TransferCallback(src, mode="policy"), probe])
    online, target_net = probe.q
    np.testing.assert_allclose(online, expected, rtol=0, atol=1e-6)
    # Both networks get the source's *online* network (paper: phi^- = phi_S).
    np.testing.assert_allclose(target_net, expected, rtol=0, atol=1e-6)
    # No gradient step happened in learn(1) with learning_starts=1: still equal afterwards.
    np.testing.assert_allclose(_q_values(target, obs)[0], expected, rtol=0, atol=1e-6)
    if as_file:
        assert _sha(src) == digest


def test_policy_transfer_leaves_the_source_untouched(source):
    obs = _random_obs()
    q_before = _q_values(source, obs)
    target = _model(type(source), "M_T2", seed=5, learning_starts=0, train_freq=1)
    target.learn(50, callback=TransferCallback(source, mode="policy"))
    for a, b in zip(q_before, _q_values(source, obs), strict=True):
        np.testing.assert_array_equal(a, b)


def test_policy_transfer_refuses_other_action_space(source):
    target = _model(
        type(source), "M_S", env_kwargs={"allow_return": False}
    )  # Discrete(3) vs Discrete(4)
    with pytest.raises(ValueError, match=r"Discrete\(4\).*Discrete\(3\)"):
        target.learn(1, callback=TransferCallback(source, mode="policy"))


def test_policy_transfer_refuses_other_observation_space(source):
    target = type(source)(
        "MlpPolicy", "CartPole-v1", policy_kwargs=SMALL, buffer_size=100, learning_starts=1
    )
    with pytest.raises(ValueError, match=r"observation space Box\(-1.0, 1.0, \(3,\).*\(4,\)"):
        target.learn(1, callback=TransferCallback(source, mode="policy"))


def test_policy_transfer_refuses_other_network_shapes(source):
    target = _model(type(source), "M_T1", policy_kwargs={"net_arch": [32]})
    q_before = _q_values(target, _random_obs())
    with pytest.raises(ValueError, match=r"source.*target"):
        target.learn(1, callback=TransferCallback(source, mode="policy"))
    np.testing.assert_array_equal(q_before[0], _q_values(target, _random_obs())[0])


def test_policy_transfer_refuses_other_architecture():
    """DQN's plain Q-network and D3QL's dueling one have different parameters."""
    dqn, d3ql = _model(DQN), _model(D3QL)
    with pytest.raises(ValueError, match="only in the target"):
        d3ql.learn(1, callback=TransferCallback(dqn, mode="policy"))


# ------------------------------------------------------------------------- experience transfer
def test_loader_reads_every_format_identically(source, tmp_path):
    pkl = tmp_path / "buffer.pkl"
    source.save_replay_buffer(pkl)
    npz = export_experiences(source, tmp_path / "all.npz")
    live = load_experiences(source)
    assert len(live) == 600 and live.timeouts.sum() == 3  # 600 steps, time limit 200
    source.save_replay_buffer(tmp_path / "named")  # SB3 writes named.pkl
    for other in (
        load_experiences(pkl),
        load_experiences(tmp_path / "named"),  # the name given to save_replay_buffer
        load_experiences(npz),
        load_experiences(source.replay_buffer),
    ):
        for name in (
            "observations",
            "actions",
            "rewards",
            "next_observations",
            "dones",
            "timeouts",
        ):
            np.testing.assert_array_equal(getattr(other, name), getattr(live, name))
        assert other.observation_space == source.observation_space
        assert other.action_space == source.action_space
    both = load_experiences([npz, source])
    assert len(both) == 1200


def test_loader_reads_optimized_and_wrapped_buffers():
    """Transitions come back in time order, as SB3 samples them, in every buffer layout."""
    obs_space, act_space = spaces.Box(-1, 1, (3,), np.float32), spaces.Discrete(4)
    rng = np.random.default_rng(0)
    chain = rng.uniform(-1, 1, (13, 3)).astype(np.float32)  # one trajectory s_0..s_12
    for optimize in (False, True):
        buffer = ReplayBuffer(
            5,
            obs_space,
            act_space,
            optimize_memory_usage=optimize,
            handle_timeout_termination=False,
        )
        for t in range(12):
            buffer.add(
                chain[t], chain[t + 1], np.array([t % 4]), np.array([t]), np.array([0]), [{}]
            )
        got = load_experiences(buffer)
        first = 12 - (4 if optimize else 5)  # the optimized buffer loses the row at pos
        np.testing.assert_array_equal(got.rewards, np.arange(first, 12))
        np.testing.assert_array_equal(got.observations, chain[first:12])
        np.testing.assert_array_equal(got.next_observations, chain[first + 1 : 13])
        np.testing.assert_array_equal(got.actions, np.arange(first, 12) % 4)


def _buffer_rows(model, start, n):
    buf = model.replay_buffer
    rows = slice(start, start + n)
    return {
        "observations": buf.observations[rows, 0],
        "next_observations": buf.next_observations[rows, 0],
        "actions": buf.actions[rows, 0, 0],
        "rewards": buf.rewards[rows, 0],
        "dones": buf.dones[rows, 0].astype(bool),
        "timeouts": buf.timeouts[rows, 0].astype(bool),
    }


def test_experience_transfer_puts_exactly_the_selected_transitions(source, tmp_path):
    path = export_experiences(source, tmp_path / "exp.npz")
    digest = _sha(path)
    selector = NearStationSelector.from_config(envs.UAVConfig.source(), radius=30)
    experiences = load_experiences(path)
    expected = experiences.subset(select_experiences(experiences, 40, selector, seed=7))
    target = _model(type(source), "M_T1", seed=3)
    callback = TransferCallback(
        mode="experience", experiences=path, n_experiences=40, selector=selector, seed=7
    )
    target.learn(1, callback=callback)
    assert callback.n_transferred == 40
    np.testing.assert_array_equal(callback.buffer_positions, np.arange(40))
    assert target.replay_buffer.pos == 41  # the 40 transferred, then the target's own step
    for name, values in _buffer_rows(target, 0, 40).items():
        np.testing.assert_array_equal(values, getattr(expected, name).astype(values.dtype))
    distances = np.hypot(*(expected.observations[:, :2].T * 100))
    assert np.all(distances <= 30)
    assert _sha(path) == digest


def test_transferred_experiences_are_sampled_in_training(source):
    target = _model(type(source), "M_T1", seed=3, learning_starts=0, train_freq=1, batch_size=64)
    sampled: list[np.ndarray] = []
    get_samples = target.replay_buffer._get_samples

    def spy(batch_inds, env=None):
        sampled.append(np.array(batch_inds))
        return get_samples(batch_inds, env)

    target.replay_buffer._get_samples = spy
    q_before = _q_values(target, _random_obs())[0]
    target.learn(
        3, callback=TransferCallback(mode="experience", experiences=source, n_experiences=500)
    )
    inds = np.concatenate(sampled)
    assert len(sampled) == 3  # one gradient step per environment step
    assert np.mean(inds < 500) > 0.9  # 500 transferred rows vs at most 3 own ones
    assert not np.allclose(q_before, _q_values(target, _random_obs())[0])


def test_hybrid_does_both_and_a_live_source_serves_as_both(source):
    target = _model(type(source), "M_T2", seed=9)
    obs = _random_obs()
    probe = _FirstGradientStep(obs)
    callback = TransferCallback(source, mode="hybrid", n_experiences=100, seed=1)
    target.learn(1, callback=[callback, probe])
    np.testing.assert_allclose(probe.q[0], _q_values(source, obs)[0], atol=1e-6)
    np.testing.assert_allclose(probe.q[1], _q_values(source, obs)[0], atol=1e-6)
    live = load_experiences(source)
    expected = live.subset(select_experiences(live, 100, None, seed=1))
    np.testing.assert_array_equal(
        _buffer_rows(target, 0, 100)["observations"], expected.observations
    )


def test_transfer_happens_once_per_model(source):
    target = _model(type(source), "M_T1")
    callback = TransferCallback(mode="experience", experiences=source, n_experiences=10)
    target.learn(5, callback=callback)
    target.learn(5, callback=callback, reset_num_timesteps=False)
    assert target.replay_buffer.pos == 10 + 5 + 5


def test_experience_transfer_into_several_envs(source):
    vec = make_vec_env(lambda: _env("M_T1"), n_envs=2)
    target = type(source)(
        "MlpPolicy", vec, policy_kwargs=SMALL, buffer_size=500, learning_starts=10
    )
    callback = TransferCallback(mode="experience", experiences=source, n_experiences=20, seed=0)
    target.learn(2, callback=callback)
    live = load_experiences(source)
    expected = live.subset(select_experiences(live, 20, None, seed=0))
    stored = target.replay_buffer.observations[:10].reshape(20, 3)
    np.testing.assert_array_equal(stored, expected.observations)
    with pytest.raises(ValueError, match="multiple of it"):
        type(source)("MlpPolicy", vec, policy_kwargs=SMALL, buffer_size=500).learn(
            1, callback=TransferCallback(mode="experience", experiences=source, n_experiences=7)
        )


# ------------------------------------------------------------------------------------- refusals
def test_mode_needs_its_inputs(tmp_path):
    with pytest.raises(ValueError, match="needs a source"):
        TransferCallback(mode="policy")
    with pytest.raises(ValueError, match="needs experiences"):
        TransferCallback(mode="experience")
    with pytest.raises(ValueError, match="needs experiences"):
        TransferCallback(tmp_path / "model.zip", mode="hybrid")  # a file is no buffer
    with pytest.raises(ValueError, match="mode must be one of"):
        TransferCallback(mode="both", experiences=tmp_path)
    with pytest.raises(ValueError, match="n_experiences"):
        TransferCallback(mode="experience", experiences=tmp_path, n_experiences=0)


def test_refusals_of_selection(source):
    target = _model(type(source), "M_T1")
    nothing = PredicateSelector(lambda e: np.zeros(len(e), bool), name="never")
    with pytest.raises(ValueError, match="leaves no experience"):
        target.learn(
            1, callback=TransferCallback(mode="experience", experiences=source, selector=nothing)
        )
    with pytest.raises(ValueError, match=r"n_experiences=601 but only 600"):
        target.learn(
            1, callback=TransferCallback(mode="experience", experiences=source, n_experiences=601)
        )


def test_refused_hybrid_changes_nothing(source):
    target = _model(type(source), "M_T1", seed=4)
    q_before = _q_values(target, _random_obs())[0]
    with pytest.raises(ValueError, match="only 600"):
        target.learn(1, callback=TransferCallback(source, mode="hybrid", n_experiences=10_000))
    np.testing.assert_array_equal(q_before, _q_values(target, _random_obs())[0])
    assert target.replay_buffer.pos == 0


def test_refusals_of_experiences_for_other_spaces(source, tmp_path):
    path = export_experiences(source, tmp_path / "ms.npz")
    nora = _model(type(source), "M_S", env_kwargs={"allow_return": False})
    with pytest.raises(
        ValueError, match=r"source's action space Discrete\(4\).*target's Discrete\(3\)"
    ):
        nora.learn(1, callback=TransferCallback(mode="experience", experiences=path))
    # Without recorded spaces the contents are checked: action 3 does not exist in Discrete(3).
    bare = load_experiences(path)
    bare = Experiences(
        *(
            getattr(bare, k)
            for k in (
                "observations",
                "actions",
                "rewards",
                "next_observations",
                "dones",
                "timeouts",
            )
        )
    )
    assert np.any(bare.actions == 3)
    with pytest.raises(ValueError, match=r"do not fit the target's action space Discrete\(3\)"):
        nora.learn(1, callback=TransferCallback(mode="experience", experiences=bare))


def test_refusal_of_buffers_that_would_corrupt_transitions(source):
    target = _model(
        type(source),
        "M_T1",
        optimize_memory_usage=True,
        replay_buffer_kwargs={"handle_timeout_termination": False},
    )
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        target.learn(1, callback=TransferCallback(mode="experience", experiences=source))
    small = _model(type(source), "M_T1", buffer_size=100)
    with pytest.raises(ValueError, match="buffer_size=100"):
        small.learn(
            1, callback=TransferCallback(mode="experience", experiences=source, n_experiences=200)
        )


def test_loader_errors(tmp_path):
    with pytest.raises(
        FileNotFoundError, match=r"no such file '.*missing.npz' \(nor '.*missing.npz.pkl'\)$"
    ):
        load_experiences(tmp_path / "missing.npz")
    with pytest.raises(FileNotFoundError, match=r"no such file '.*buffer.pkl'$"):
        load_experiences(tmp_path / "buffer.pkl")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(ValueError, match="unknown file type"):
        load_experiences(tmp_path / "x.txt")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not an experience file"):
        load_experiences(tmp_path / "other.npz")
    with pytest.raises(ValueError, match="cannot read"):
        load_experiences(42)


def test_failed_export_keeps_the_existing_file(source, tmp_path):
    path = export_experiences(source, tmp_path / "keep.npz", n_experiences=10)
    digest = _sha(path)
    with pytest.raises(ValueError, match="only 600"):
        export_experiences(source, path, n_experiences=10_000)
    assert _sha(path) == digest
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.npz"]  # no temporary left


# ------------------------------------------------------------------------------------ selectors
def _synthetic(xy_metres, energy=0.5) -> Experiences:
    n = len(xy_metres)
    obs = np.column_stack([np.asarray(xy_metres) / 100.0, np.full(n, energy)]).astype(np.float32)
    z = np.zeros(n)
    return Experiences(obs, z.astype(np.int64), z.astype(np.float32), obs, z > 0, z > 0)


def test_near_station_selector_reads_distance_from_the_observation():
    exp = _synthetic([(0, 0), (3, 4), (6, 8), (60, 0), (0, 9.9)])
    assert NearStationSelector(radius=5).mask(exp).tolist() == [True, True, False, False, False]
    assert NearStationSelector(radius=10).mask(exp).tolist() == [True, True, True, False, True]
    off = NearStationSelector(radius=5, station=(60.0, 0.0))
    assert off.mask(exp).tolist() == [False, False, False, True, False]
    scaled = NearStationSelector(radius=5, area_size=50.0)  # obs x 50 m: (3,4) -> 2.5 m away
    np.testing.assert_allclose(scaled.distance(exp)[:3], [0, 2.5, 5])
    replenishing = _synthetic([(-100, -100)], energy=-1.0)
    assert not NearStationSelector(radius=1000).mask(replenishing).any()
    with pytest.raises(ValueError, match="radius"):
        NearStationSelector(radius=0)


def test_uniform_selection_is_seeded_sorted_and_without_repeats():
    exp = _synthetic(np.zeros((1000, 2)))
    a = select_experiences(exp, 100, None, seed=1)
    assert np.array_equal(a, select_experiences(exp, 100, None, seed=1))
    assert not np.array_equal(a, select_experiences(exp, 100, None, seed=2))
    assert len(np.unique(a)) == 100 and np.all(np.diff(a) > 0)
    # A plain callable is a predicate hook.
    even = select_experiences(exp, None, lambda e: np.arange(len(e)) % 2 == 0)
    np.testing.assert_array_equal(even, np.arange(0, 1000, 2))
    with pytest.raises(ValueError, match="bool array"):
        select_experiences(exp, None, lambda e: np.arange(len(e)))


def test_an_empty_source_buffer_is_refused_with_the_way_out(tmp_path):
    from envs import UAVDataCollectionEnv
    from sb3_d3ql import D3QL, TransferCallback

    D3QL("MlpPolicy", UAVDataCollectionEnv(), learning_starts=0).learn(20).save(tmp_path / "s")
    source = D3QL.load(tmp_path / "s")  # a loaded model: its buffer is empty
    target = D3QL("MlpPolicy", UAVDataCollectionEnv(), learning_starts=0)
    before = [p.detach().clone() for p in target.policy.parameters()]
    with pytest.raises(ValueError, match=r"holds no transitions.*save_replay_buffer"):
        target.learn(1, callback=TransferCallback(source, mode="hybrid"))
    assert all((a == b).all() for a, b in zip(before, target.policy.parameters(), strict=True))


def _decision_env(scenario="M_S", **kwargs):
    from envs.wrappers import DecisionWrapper

    return DecisionWrapper(_env(scenario), segment=15, **kwargs)


@pytest.fixture(scope="module")
def decision_source():
    """A D3QL source trained briefly on M_S's 15-m decisions (offset 0.4)."""
    model = D3QL(
        "MlpPolicy",
        _decision_env(reward_offset=0.4),
        learning_starts=500,
        buffer_size=2_000,
        policy_kwargs=SMALL,
        seed=0,
    )
    return model.learn(300)


def test_experience_transfer_into_a_semi_mdp_n_step_buffer_keeps_each_transition_whole(
    decision_source,
):
    from sb3_d3ql.common.buffers import SemiMDPReplayBuffer

    experiences = load_experiences(decision_source)
    target = D3QL(
        "MlpPolicy",
        _decision_env("M_T1", reward_offset=0.4),
        n_steps=3,
        learning_starts=100,
        buffer_size=2_000,
        train_freq=1,
        policy_kwargs=SMALL,
        seed=0,
    )
    callback = TransferCallback(mode="experience", experiences=experiences, n_experiences=50)
    target.learn(1, callback=callback)
    buffer = target.replay_buffer
    assert isinstance(buffer, SemiMDPReplayBuffer) and buffer.pos == 51
    # Transferred rows are not consecutive in time: an n-step sample of one is that row alone.
    data = buffer._get_samples(np.arange(50))
    np.testing.assert_allclose(data.rewards.numpy().ravel(), buffer.rewards[:50, 0], rtol=1e-6)
    np.testing.assert_allclose(
        data.next_observations.numpy(), buffer.next_observations[:50, 0], rtol=1e-6
    )
    np.testing.assert_allclose(
        data.discounts.numpy().ravel(), target.gamma ** buffer.slots[:50, 0], rtol=1e-5
    )
    # Only the chains are cut: the done flags are the source's.
    np.testing.assert_array_equal(
        buffer.dones[:50, 0], experiences.dones[callback.selected_indices].astype(np.float32)
    )


def test_experiences_of_another_decision_format_are_refused(source, decision_source, tmp_path):
    # Per-slot experiences (raw rewards, one slot each) into a decision-level learner.
    decisions = D3QL("MlpPolicy", _decision_env(reward_offset=0.4), policy_kwargs=SMALL)
    with pytest.raises(ValueError, match=r"per-step \(no decision format\), the target learns"):
        decisions.learn(1, callback=TransferCallback(mode="experience", experiences=source))
    # Decisions into a per-slot learner: their durations would be dropped.
    per_slot = _model(D3QL)
    with pytest.raises(ValueError, match=r"are gamma=0.99, reward_offset=0.4.*per-step"):
        per_slot.learn(1, callback=TransferCallback(mode="experience", experiences=decision_source))
    # Another offset; and the format survives an experience file.
    path = export_experiences(decision_source, tmp_path / "d.npz", n_experiences=20)
    assert load_experiences(path).decision_format == decision_source.decision_format
    other = D3QL("MlpPolicy", _decision_env(reward_offset=0.0), policy_kwargs=SMALL)
    with pytest.raises(ValueError, match=r"reward_offset=0\.4.*reward_offset=0\.0"):
        other.learn(1, callback=TransferCallback(mode="experience", experiences=path))
    # The same format, another scenario: accepted.
    same = D3QL(
        "MlpPolicy", _decision_env("M_T1", reward_offset=0.4), policy_kwargs=SMALL, buffer_size=500
    )
    callback = TransferCallback(mode="experience", experiences=path)
    same.learn(1, callback=callback)
    assert callback.n_transferred == 20


def test_n_experiences_is_compared_with_transitions_not_rows(source):
    vec = make_vec_env(lambda: _env("M_T1"), n_envs=2)
    # buffer_size=500 with 2 envs: 250 rows of 2 transitions; 400 experiences fit.
    target = D3QL("MlpPolicy", vec, policy_kwargs=SMALL, buffer_size=500, learning_starts=10)
    callback = TransferCallback(mode="experience", experiences=source, n_experiences=400)
    target.learn(2, callback=callback)
    assert callback.n_transferred == 400
    small = D3QL("MlpPolicy", vec, policy_kwargs=SMALL, buffer_size=300, learning_starts=10)
    with pytest.raises(ValueError, match=r"150 rows of n_envs=2: 300 transitions"):
        small.learn(
            2, callback=TransferCallback(mode="experience", experiences=source, n_experiences=400)
        )


@pytest.mark.parametrize("as_file", [False, True], ids=["live", "zip"])
def test_policy_transfer_gives_a_centering_target_the_sources_reward_rate(tmp_path, as_file):
    """The transferred Q-values are relative to the source's reward rate, so a target that
    centers its rewards starts from it, and GreedyRewardRate(initial=None) keeps it."""
    from sb3_d3ql import GreedyRewardRate

    centering = {"reward_centering": True, "centering_step_size": 0.0}
    source = _model(D3QL, learning_starts=100, **centering).learn(20)  # 20 experiences
    source.average_reward = 0.4321
    if as_file:
        source.save(tmp_path / "source")
    given = str(tmp_path / "source.zip") if as_file else source
    for mode in ("policy", "hybrid"):
        target = _model(D3QL, learning_starts=1_000, **centering)
        transfer = TransferCallback(given, mode=mode, experiences=source, n_experiences=1)
        # learning_starts not reached: no greedy decision, the rate stays the transferred one.
        target.learn(5, callback=[transfer, GreedyRewardRate(horizon=100)])
        assert transfer.rate_transferred and target.average_reward == pytest.approx(0.4321)
    # Experience transfer copies no Q-values, hence no rate; nor does a non-centering target.
    target = _model(D3QL, learning_starts=1_000, **centering)
    transfer = TransferCallback(source, mode="experience", n_experiences=1)
    target.learn(5, callback=[transfer, GreedyRewardRate(horizon=100)])
    assert not transfer.rate_transferred and target.average_reward == 0.0
    target = _model(D3QL, learning_starts=1_000)
    transfer = TransferCallback(given, mode="policy")
    target.learn(5, callback=transfer)
    assert not transfer.rate_transferred and target.average_reward == 0.0


def test_a_truncated_experience_file_is_refused_naming_it(source, tmp_path):
    path = export_experiences(source, tmp_path / "exp.npz")
    data = path.read_bytes()
    for cut in (len(data) // 2, 10):
        broken = tmp_path / f"cut{cut}.npz"
        broken.write_bytes(data[:cut])
        with pytest.raises(ValueError, match=rf"'{broken}' is not a readable .npz experience"):
            load_experiences(broken)
