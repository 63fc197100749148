"""Policy transfer (paper Algorithm 3, PT): start the target from the source's network.

The source is a live SB3 model or a saved ``.zip`` (read with SB3's ``load_from_zip_file``,
never written). Its spaces and every parameter shape must match the target's. The paper
re-initialises *both* the Q-network and the target Q-network with the source's Q-network
``phi_S``: for each online/target module pair the policy has (``q_net``/``q_net_target`` of
DQN and D3QL, ``quantile_net``/``quantile_net_target`` of QR-DQN, ``critic``/``critic_target``
of SAC/TD3), the target module receives the source's *online* parameters.
"""

from __future__ import annotations

import os
import pathlib
from dataclasses import dataclass
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.save_util import load_from_zip_file

#: (online, target) module names of the policies of SB3 / sb3-contrib off-policy algorithms.
ONLINE_TARGET_PAIRS = (
    ("q_net", "q_net_target"),
    ("quantile_net", "quantile_net_target"),
    ("critic", "critic_target"),
)


@dataclass(frozen=True)
class SourcePolicy:
    """What policy transfer needs from a source: its spaces and policy parameters, and the
    reward rate its Q-values are relative to (``average_reward`` of a D3QL trained with
    ``reward_centering``; ``None`` otherwise)."""

    observation_space: spaces.Space
    action_space: spaces.Space
    state_dict: dict[str, th.Tensor]
    name: str
    average_reward: float | None = None


def load_source_policy(source: Any) -> SourcePolicy:
    """Read a source model: a live model (with ``policy``) or a path to a saved ``.zip``."""
    if isinstance(source, (str, os.PathLike)):
        path = pathlib.Path(source)
        if not path.is_file() and path.with_suffix(".zip").is_file():
            path = path.with_suffix(".zip")
        if not path.is_file():
            raise FileNotFoundError(f"source: no such model file {str(source)!r}")
        data, params, _ = load_from_zip_file(path, device="cpu")
        if data is None or "policy" not in params:
            raise ValueError(f"source: {str(path)!r} is not a saved SB3 model with a policy")
        return SourcePolicy(
            data["observation_space"],
            data["action_space"],
            params["policy"],
            str(path),
            _centered_rate(data),
        )
    policy = getattr(source, "policy", None)
    if policy is None or not hasattr(policy, "state_dict"):
        raise ValueError(
            f"source must be an SB3 model with a policy or a path to a saved .zip model, "
            f"got {type(source).__name__}"
        )
    state = {k: v.detach().clone() for k, v in policy.state_dict().items()}
    rate = _centered_rate(vars(source))
    return SourcePolicy(
        source.observation_space, source.action_space, state, type(source).__name__, rate
    )


def _centered_rate(data: dict[str, Any]) -> float | None:
    """The ``average_reward`` of a model's attributes (or saved data) if it learned with
    ``reward_centering``, else ``None``."""
    if not data.get("reward_centering", False) or data.get("average_reward") is None:
        return None
    return float(data["average_reward"])


def check_spaces(
    what: str,
    source_obs: spaces.Space | None,
    source_act: spaces.Space | None,
    target_obs: spaces.Space,
    target_act: spaces.Space,
) -> None:
    """Raise ``ValueError`` naming both sides if an (known) observation/action space differs."""
    for side, src, tgt in (
        ("observation", source_obs, target_obs),
        ("action", source_act, target_act),
    ):
        if src is not None and src != tgt:
            raise ValueError(
                f"{what}: the source's {side} space {src} differs from the target's {tgt}; "
                "transfer needs identical spaces"
            )


def transferred_state_dict(source: SourcePolicy, target_policy: th.nn.Module) -> dict:
    """The source's parameters shaped for ``target_policy``, online copied into target nets.

    :raises ValueError: naming both sides, if a parameter is missing or has another shape.
    """
    target_state = target_policy.state_dict()
    missing = sorted(set(target_state) - set(source.state_dict))
    extra = sorted(set(source.state_dict) - set(target_state))
    if missing or extra:
        raise ValueError(
            f"policy transfer: the source network ({source.name}) and the target's "
            f"({type(target_policy).__name__}) differ: parameters only in the target "
            f"{missing[:6]}, only in the source {extra[:6]}"
        )
    for key, value in target_state.items():
        if tuple(source.state_dict[key].shape) != tuple(value.shape):
            raise ValueError(
                f"policy transfer: parameter {key!r} has shape "
                f"{tuple(source.state_dict[key].shape)} in the source ({source.name}) and "
                f"{tuple(value.shape)} in the target ({type(target_policy).__name__})"
            )
    state = dict(source.state_dict)
    for online, target in ONLINE_TARGET_PAIRS:
        prefix = f"{online}."
        for key in [k for k in state if k.startswith(prefix)]:
            target_key = f"{target}.{key[len(prefix) :]}"
            if target_key in state:
                state[target_key] = state[key]
    return state


def policy_transfer_state(source: Any, model: Any) -> tuple[SourcePolicy, dict[str, Any]]:
    """Load and check the source (spaces, network shapes) without touching ``model``.

    :return: the loaded source and the state dict that :func:`transfer_policy` would load.
    """
    loaded = source if isinstance(source, SourcePolicy) else load_source_policy(source)
    check_spaces(
        "policy transfer",
        loaded.observation_space,
        loaded.action_space,
        model.observation_space,
        model.action_space,
    )
    return loaded, transferred_state_dict(loaded, model.policy)


def transfer_policy(source: Any, model: Any) -> SourcePolicy:
    """Copy the source's network into ``model.policy`` (online and target networks).

    The optimizer state is left as it is (fresh for a new model), as in the paper.
    """
    loaded, state = policy_transfer_state(source, model)
    with th.no_grad():
        model.policy.load_state_dict(state)
    return loaded
