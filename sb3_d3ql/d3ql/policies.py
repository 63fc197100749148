"""Dueling Q-networks (paper eq. 12-14; Wang et al., 2016) and the D3QL policies.

The network is ``features extractor -> shared layers -> (value stream, advantage stream) -> Q``:

- the value stream ``V(s; xi)`` ends in one unit, the advantage stream ``D(s, a; psi)`` in one unit
  per action;
- ``Q = V + (D - mean_a D)`` with ``dueling_aggregation="mean"`` (eq. 14, the default), or
  ``Q = V + (D - max_a D)`` with ``"max"`` (eq. 13).

``net_arch`` takes either form:

- a list of layer sizes, e.g. ``[64, 64]``: the shared layers; each stream is then one linear layer
  (so a D3QL with ``net_arch=[64, 64]`` has the hidden layers of a DQN with the same ``net_arch``);
- a dict ``dict(shared=[64], value=[64], advantage=[64])``: the hidden layers of the shared trunk
  and of each stream (each stream ends with its own linear output layer); a missing key means
  no hidden layer there.

The default is ``[64, 64]`` (as SB3's DQN) and ``[]`` with the ``NatureCNN`` extractor.
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    CombinedExtractor,
    FlattenExtractor,
    NatureCNN,
    create_mlp,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.dqn.policies import DQNPolicy
from torch import nn

#: Accepted values of ``dueling_aggregation``: "mean" (eq. 14) or "max" (eq. 13).
DUELING_AGGREGATIONS = ("mean", "max")
DuelingAggregation = Literal["mean", "max"]
#: ``net_arch`` of a dueling network: shared layer sizes, or a dict of the three parts.
DuelingNetArch = list[int] | dict[str, list[int]]
_NET_ARCH_KEYS = ("shared", "value", "advantage")


class DuelingLayers(NamedTuple):
    """Hidden-layer sizes of the shared trunk and of the value and advantage streams."""

    shared: list[int]
    value: list[int]
    advantage: list[int]


def _layer_sizes(sizes: Any, where: str) -> list[int]:
    if not isinstance(sizes, (list, tuple)) or not all(
        isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in sizes
    ):
        raise ValueError(
            f"{where} must be a list of positive integers (layer sizes), got {sizes!r}"
        )
    return list(sizes)


def parse_dueling_net_arch(net_arch: DuelingNetArch | None) -> DuelingLayers:
    """Read ``net_arch`` in one of its two documented forms (see the module docstring).

    :param net_arch: a list of shared layer sizes, a dict with keys among
        ``"shared"``, ``"value"``, ``"advantage"``, or ``None`` for ``[64, 64]``.
    :raises ValueError: if the form, a key or a layer size is not accepted.
    """
    if net_arch is None:
        return DuelingLayers([64, 64], [], [])
    if isinstance(net_arch, dict):
        unknown = sorted(set(net_arch) - set(_NET_ARCH_KEYS))
        if unknown:
            raise ValueError(
                f"net_arch has unknown key(s) {unknown}; accepted keys: {', '.join(_NET_ARCH_KEYS)}"
            )
        return DuelingLayers(
            *(_layer_sizes(net_arch.get(key, []), f"net_arch[{key!r}]") for key in _NET_ARCH_KEYS)
        )
    return DuelingLayers(_layer_sizes(net_arch, "net_arch"), [], [])


def check_dueling_aggregation(aggregation: str) -> DuelingAggregation:
    """Return ``aggregation`` if it is ``"mean"`` or ``"max"``, else raise ``ValueError``."""
    if aggregation not in DUELING_AGGREGATIONS:
        raise ValueError(
            f"dueling_aggregation must be one of {DUELING_AGGREGATIONS}, got {aggregation!r}"
        )
    return aggregation  # type: ignore[return-value]


def dueling_aggregate(
    value: th.Tensor, advantage: th.Tensor, aggregation: DuelingAggregation = "mean"
) -> th.Tensor:
    """Combine the two streams into Q-values.

    :param value: ``V(s)``, shape ``(batch, 1)``.
    :param advantage: ``D(s, a)``, shape ``(batch, n_actions)``.
    :param aggregation: ``"mean"``: ``Q = V + D - mean_a D`` (eq. 14);
        ``"max"``: ``Q = V + D - max_a D`` (eq. 13).
    :return: ``Q(s, a)``, shape ``(batch, n_actions)``.
    """
    if aggregation == "mean":
        baseline = advantage.mean(dim=1, keepdim=True)
    else:
        baseline = advantage.max(dim=1, keepdim=True).values
    return value + (advantage - baseline)


class DuelingQNetwork(BasePolicy):
    """Dueling action-value network (paper Fig. 4, eq. 12-14).

    :param observation_space: Observation space
    :param action_space: Action space (``Discrete``)
    :param features_extractor: the features extractor (not shared with the target network)
    :param features_dim: number of features it outputs
    :param net_arch: shared layers (a list) or ``dict(shared=..., value=..., advantage=...)``
    :param activation_fn: Activation function after each hidden layer
    :param normalize_images: Whether to divide image observations by 255
    :param dueling_aggregation: ``"mean"`` (eq. 14) or ``"max"`` (eq. 13)
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: DuelingNetArch | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        dueling_aggregation: DuelingAggregation = "mean",
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
        )
        layers = parse_dueling_net_arch(net_arch)
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.dueling_aggregation = check_dueling_aggregation(dueling_aggregation)
        action_dim = int(self.action_space.n)
        latent_dim = layers.shared[-1] if layers.shared else features_dim
        self.shared_net = nn.Sequential(*create_mlp(features_dim, -1, layers.shared, activation_fn))
        self.value_net: nn.Module | None = None
        self.advantage_net: nn.Module | None = None
        self.streams_head: nn.Linear | None = None
        if layers.value or layers.advantage:
            self.value_net = nn.Sequential(*create_mlp(latent_dim, 1, layers.value, activation_fn))
            self.advantage_net = nn.Sequential(
                *create_mlp(latent_dim, action_dim, layers.advantage, activation_fn)
            )
        else:
            # Both streams are one linear layer of the same input: one layer computes them,
            # output 0 is V(s) and outputs 1..n are D(s, .) (the same function and the same
            # initialisation as two layers, in fewer operations).
            self.streams_head = nn.Linear(latent_dim, 1 + action_dim)
            # Eq. 14 on (V, D) as one product: Q = [V, D] @ M with M = [1; I - 1/n]
            mean_aggregation = th.cat(
                (th.ones(1, action_dim), th.eye(action_dim) - 1.0 / action_dim)
            )
            self.register_buffer("mean_aggregation", mean_aggregation, persistent=False)

    def forward_streams(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor]:
        """The two streams: ``V(s)``, shape ``(batch, 1)``; ``D(s, a)``, ``(batch, n_actions)``."""
        latent = self.shared_net(self.extract_features(obs, self.features_extractor))
        if self.streams_head is not None:
            out = self.streams_head(latent)
            return out[:, :1], out[:, 1:]
        return self.value_net(latent), self.advantage_net(latent)  # type: ignore[misc]

    def forward(self, obs: PyTorchObs) -> th.Tensor:
        """Q-values ``(batch, n_actions)`` from the aggregated streams."""
        if self.streams_head is not None and self.dueling_aggregation == "mean":
            latent = self.shared_net(self.extract_features(obs, self.features_extractor))
            return self.streams_head(latent) @ self.mean_aggregation
        value, advantage = self.forward_streams(obs)
        return dueling_aggregate(value, advantage, self.dueling_aggregation)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # Greedy action (exploration is done by the algorithm's ``predict``)
        return self(observation).argmax(dim=1).reshape(-1)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                features_dim=self.features_dim,
                activation_fn=self.activation_fn,
                features_extractor=self.features_extractor,
                dueling_aggregation=self.dueling_aggregation,
            )
        )
        return data


class DuelingDQNPolicy(DQNPolicy):
    """Policy with a dueling Q-network and its target network, for :class:`~sb3_d3ql.D3QL`.

    Same parameters as SB3's ``DQNPolicy``, with ``net_arch`` in either form of
    :func:`parse_dueling_net_arch`, plus:

    :param dueling_aggregation: ``"mean"`` (eq. 14, default) or ``"max"`` (eq. 13)
    """

    q_net: DuelingQNetwork  # type: ignore[assignment]
    q_net_target: DuelingQNetwork  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: DuelingNetArch | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        dueling_aggregation: DuelingAggregation = "mean",
    ) -> None:
        # Validated and set before DQNPolicy.__init__, which builds the networks (plain values
        # may be set on an nn.Module before its __init__).
        parse_dueling_net_arch(net_arch)
        self.dueling_aggregation = check_dueling_aggregation(dueling_aggregation)
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,  # type: ignore[arg-type]
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
        )

    def make_q_net(self) -> DuelingQNetwork:  # type: ignore[override]
        # Separate features extractors for the online and target networks
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return DuelingQNetwork(**net_args, dueling_aggregation=self.dueling_aggregation).to(
            self.device
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(dueling_aggregation=self.dueling_aggregation)
        return data


MlpPolicy = DuelingDQNPolicy


class CnnPolicy(DuelingDQNPolicy):
    """:class:`DuelingDQNPolicy` with the ``NatureCNN`` features extractor, for images."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: DuelingNetArch | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = NatureCNN,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        dueling_aggregation: DuelingAggregation = "mean",
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            dueling_aggregation,
        )


class MultiInputPolicy(DuelingDQNPolicy):
    """:class:`DuelingDQNPolicy` with the ``CombinedExtractor``, for ``Dict`` observations."""

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Schedule,
        net_arch: DuelingNetArch | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        features_extractor_class: type[BaseFeaturesExtractor] = CombinedExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        dueling_aggregation: DuelingAggregation = "mean",
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            dueling_aggregation,
        )
