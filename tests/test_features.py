"""RBFFeaturesExtractor: per-dimension Gaussian encodings of a Box observation."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch as th

from envs import UAVDataCollectionEnv
from sb3_d3ql import D3QL
from sb3_d3ql.common.features import RBFFeaturesExtractor


def test_encoding_shape_and_peaks():
    space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    extractor = RBFFeaturesExtractor(space, n_centers=[5, 5, 3])
    assert extractor.features_dim == 3 + 13
    obs = th.tensor([[-1.0, 0.5, 0.0]])
    out = extractor(obs)[0]
    np.testing.assert_allclose(out[:3].numpy(), obs[0].numpy())  # raw values first
    x, y, e = out[3:8], out[8:13], out[13:16]
    assert x.argmax() == 0 and x[0] == pytest.approx(1.0)  # x = -1: the first centre
    assert y.argmax() == 3 and y[3] == pytest.approx(1.0)  # y = 0.5: centre 3 of 5
    assert e.argmax() == 1 and e[1] == pytest.approx(1.0)  # e = 0: the middle centre
    assert x[1] == pytest.approx(np.exp(-0.5))  # one spacing away: exp(-1/2)


@pytest.mark.parametrize(
    ("space", "kwargs", "message"),
    [
        (gym.spaces.Box(-np.inf, np.inf, shape=(2,)), {}, "finite bounds"),
        (gym.spaces.Box(-1, 1, shape=(2, 2)), {}, "flat Box"),
        (gym.spaces.Box(-1, 1, shape=(2,)), {"n_centers": [3]}, "n_centers must be"),
        (gym.spaces.Box(-1, 1, shape=(2,)), {"n_centers": 1}, "n_centers must be"),
    ],
)
def test_bad_spaces_and_counts(space, kwargs, message):
    with pytest.raises(ValueError, match=message):
        RBFFeaturesExtractor(space, **kwargs)


def test_d3ql_trains_on_the_encoding_and_reloads(tmp_path):
    kwargs = {
        "features_extractor_class": RBFFeaturesExtractor,
        "features_extractor_kwargs": {"n_centers": 7},
    }
    model = D3QL("MlpPolicy", UAVDataCollectionEnv(), policy_kwargs=kwargs, learning_starts=10)
    model.learn(64)
    obs = np.random.default_rng(0).uniform(-1, 1, (16, 3)).astype(np.float32)
    model.save(tmp_path / "rbf")
    loaded = D3QL.load(tmp_path / "rbf")
    np.testing.assert_array_equal(model.predict(obs)[0], loaded.predict(obs)[0])
    assert loaded.q_net.features_extractor.features_dim == 3 + 21


@pytest.mark.parametrize("n_centers", [4, [4, 6, 3]])
def test_every_feature_is_its_dimensions_gaussian_in_dimension_major_order(n_centers):
    # Equal counts broadcast over a (batch, d, n) view, unequal ones gather columns: both
    # give the raw values, then dimension 0's centres, dimension 1's, ...
    low, high = np.array([-1.0, 0.0, -2.0]), np.array([1.0, 3.0, 2.0])
    space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32))
    extractor = RBFFeaturesExtractor(space, n_centers=n_centers)
    counts = [n_centers] * 3 if isinstance(n_centers, int) else n_centers
    obs = np.random.default_rng(1).uniform(low, high, (8, 3)).astype(np.float32)
    expected = [obs]
    for i, count in enumerate(counts):
        centers = np.linspace(low[i], high[i], count)
        width = centers[1] - centers[0]
        expected.append(np.exp(-0.5 * ((obs[:, i : i + 1] - centers) / width) ** 2))
    out = extractor(th.as_tensor(obs)).numpy()
    np.testing.assert_allclose(out, np.concatenate(expected, axis=1), rtol=1e-5, atol=1e-6)
    # The broadcast path is the gather path's arithmetic, element by element.
    gather = copy.deepcopy(extractor)
    gather._grid = None
    np.testing.assert_array_equal(gather(th.as_tensor(obs)).numpy(), out)
