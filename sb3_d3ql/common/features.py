"""Input encodings for low-dimensional Box observations: Gaussian RBF features per dimension.

:class:`RBFFeaturesExtractor` encodes each observation dimension separately by Gaussian radial
basis functions on an even grid over the dimension's bounds (plus the raw value). The network
on top still learns every interaction, but sharp features of the value function (the
distance-dependent cost of a return next to the station, an energy threshold) no longer need
many layers of a smooth MLP to express: a known remedy for the spectral bias of MLPs on
low-dimensional inputs. It reads only the observation: nothing of the model (no packet
probabilities, no solver output).
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor


class RBFFeaturesExtractor(BaseFeaturesExtractor):
    """Per-dimension Gaussian RBF encoding of a flat ``Box`` observation.

    Output shape ``(batch, d + sum(n_centers))`` for an observation of shape ``(batch, d)``:
    the raw observation followed by ``exp(-((x_i - c_ij) / w_i)^2 / 2)`` for centres
    ``c_ij`` evenly spaced over ``[low_i, high_i]`` and width ``w_i`` = their spacing.

    :param observation_space: a flat ``Box`` with finite bounds.
    :param n_centers: centres per dimension (an int for all, or one per dimension; each >= 2).
    """

    def __init__(self, observation_space: gym.spaces.Box, n_centers: int | Sequence[int] = 21):
        if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(f"observation_space must be a flat Box, got {observation_space}")
        low, high = (
            observation_space.low.astype(np.float64),
            observation_space.high.astype(np.float64),
        )
        if not (np.isfinite(low).all() and np.isfinite(high).all()):
            raise ValueError("observation_space must have finite bounds for an RBF encoding")
        dim = observation_space.shape[0]
        counts = [n_centers] * dim if isinstance(n_centers, (int, np.integer)) else list(n_centers)
        if len(counts) != dim or any(not isinstance(c, (int, np.integer)) or c < 2 for c in counts):
            raise ValueError(
                f"n_centers must be an integer >= 2 or {dim} of them, got {n_centers!r}"
            )
        super().__init__(observation_space, features_dim=dim + int(sum(counts)))
        self.n_centers = [int(c) for c in counts]
        centers, widths, dims = [], [], []
        for i, c in enumerate(counts):
            grid = np.linspace(low[i], high[i], c)
            centers.append(grid)
            widths.append(np.full(c, grid[1] - grid[0]))
            dims.append(np.full(c, i))
        self.register_buffer("centers", th.as_tensor(np.concatenate(centers), dtype=th.float32))
        self.register_buffer("widths", th.as_tensor(np.concatenate(widths), dtype=th.float32))
        self.register_buffer("dims", th.as_tensor(np.concatenate(dims), dtype=th.long))
        #: ``(d, n)`` when every dimension has the same ``n`` centres: the forward pass then
        #: broadcasts over a ``(batch, d, n)`` view instead of gathering columns (the same
        #: arithmetic, element by element, in about two thirds of the time).
        self._grid = (dim, self.n_centers[0]) if len(set(self.n_centers)) == 1 else None

    def forward(self, observations: th.Tensor) -> th.Tensor:
        x = observations.float()
        if self._grid is None:
            z = (x.index_select(1, self.dims) - self.centers) / self.widths
        else:
            z = (x.unsqueeze(-1) - self.centers.view(self._grid)) / self.widths.view(self._grid)
            z = z.flatten(1)
        return th.cat([x, th.exp(-0.5 * z * z)], dim=1)
