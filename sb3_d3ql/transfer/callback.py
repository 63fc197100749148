"""D3QL-TL (paper Algorithm 3) as an SB3 callback: experience, policy or hybrid transfer.

``D3QL("MlpPolicy", target_env).learn(n, callback=TransferCallback(...))``: at the start of
training (``BaseCallback._on_training_start``, before the first environment step) the callback

- ``"policy"`` (PT): copies the source's Q-network into the online *and* target networks;
- ``"experience"`` (ET): appends the selected source experiences to ``model.replay_buffer``
  with SB3's own ``ReplayBuffer.extend``/``add``;
- ``"hybrid"``: both (everything is checked before anything is changed).

It works for any SB3 off-policy algorithm with a ``replay_buffer`` (ET) and a policy of the
same architecture as the source's (PT), and composes with other callbacks in a
``CallbackList`` (put it first, so that callbacks evaluating at the start see the transferred
network). It transfers once per model: a later ``learn`` call on the same model is untouched.

``learning_starts`` (SB3 off-policy semantics): gradient steps begin only once the model has
taken more than ``learning_starts`` *environment* steps of its own; transferred experiences do
not count. During those first ``learning_starts`` steps the actions are sampled uniformly at
random (the transferred network does not act yet). After that, every mini-batch is drawn from
the whole buffer, transferred experiences included: uniformly, or by priority in a prioritized
buffer, which gives each transferred row the largest priority seen so far, as any new row.
For transferred experiences to shape training from the start, use a small
``learning_starts`` (the paper's Algorithm 3 trains from step 1: ``learning_starts=0``).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback

from sb3_d3ql.common.buffers import decision_format_items
from sb3_d3ql.transfer.experiences import Experiences, ExperienceSource, load_experiences
from sb3_d3ql.transfer.policy import check_spaces, policy_transfer_state
from sb3_d3ql.transfer.selection import ExperienceSelector, Predicate, select_experiences

#: Accepted transfer modes: experience transfer, policy transfer, or both.
MODES = ("experience", "policy", "hybrid")
TransferMode = Literal["experience", "policy", "hybrid"]


def check_experiences(experiences: Experiences, model: Any) -> None:
    """Refuse experiences that do not fit ``model``'s spaces (error names both sides)."""
    check_spaces(
        "experience transfer",
        experiences.observation_space,
        experiences.action_space,
        model.observation_space,
        model.action_space,
    )
    obs_space, act_space = model.observation_space, model.action_space
    if isinstance(obs_space, spaces.Box):
        if experiences.observation_shape != obs_space.shape:
            raise ValueError(
                f"experience transfer: the source's observations have shape "
                f"{experiences.observation_shape}, the target's observation space {obs_space}"
            )
        for name in ("observations", "next_observations"):
            values = getattr(experiences, name)
            if np.any(values < obs_space.low) or np.any(values > obs_space.high):
                raise ValueError(
                    f"experience transfer: source {name} lie outside the target's "
                    f"observation space {obs_space}"
                )
    if isinstance(act_space, spaces.Discrete):
        actions = experiences.actions.reshape(len(experiences), -1)
        if (
            actions.shape[1] != 1
            or np.any(actions < act_space.start)
            or np.any(actions >= act_space.start + act_space.n)
        ):
            raise ValueError(
                f"experience transfer: source actions (range {actions.min()}..{actions.max()}, "
                f"shape {experiences.actions.shape[1:]}) do not fit the target's action "
                f"space {act_space}"
            )


def check_decision_format(experiences: Experiences, model: Any) -> None:
    """Refuse experiences of another decision format than ``model``'s: per-step experiences
    (raw rewards) in a decision-level learner, decisions in a per-step learner (their durations
    would be dropped and they would bootstrap with ``gamma`` instead of ``gamma ** slots``), or
    decisions of another gamma, reward offset, segment, hold or zone ends."""
    target = decision_format_items(getattr(model, "decision_format", None))
    source = decision_format_items(experiences.decision_format)
    if source is None and experiences.slots is not None and np.any(experiences.slots != 1):
        raise ValueError(
            "experience transfer: the source's transitions last several slots (semi-MDP "
            "decisions) but record no decision format (gamma, reward offset, segment), so "
            "they cannot be checked against the target's; export them from a model trained "
            "with this version"
        )
    if source != target:

        def describe(items: dict[str, Any] | None) -> str:
            if items is None:
                return "per-step (no decision format)"
            return ", ".join(f"{k}={v!r}" for k, v in items.items())

        raise ValueError(
            "experience transfer: the source's experiences are "
            f"{describe(source)}, the target learns {describe(target)}; transfer between "
            "learners of the same decision format"
        )


def check_target_buffer(buffer: Any, n_experiences: int) -> ReplayBuffer:
    """Refuse replay buffers in which inserted transitions would not be valid samples."""
    if not isinstance(buffer, ReplayBuffer) or isinstance(buffer, DictReplayBuffer):
        raise ValueError(
            "experience transfer needs a target with an SB3 ReplayBuffer (Box or Discrete "
            f"observations), got {type(buffer).__name__}"
        )
    if buffer.optimize_memory_usage:
        raise ValueError(
            "experience transfer: the target's replay buffer has optimize_memory_usage=True "
            "(next observations are read from the next row), so inserted transitions would be "
            "corrupted; accepted: optimize_memory_usage=False"
        )
    if isinstance(buffer, NStepReplayBuffer) and buffer.n_steps > 1:
        raise ValueError(
            f"experience transfer: the target's NStepReplayBuffer (n_steps={buffer.n_steps}) "
            "would chain unrelated transferred transitions; accepted: n_steps=1"
        )
    if n_experiences > buffer.buffer_size * buffer.n_envs:
        raise ValueError(
            f"experience transfer: {n_experiences} experiences do not fit the target's replay "
            f"buffer (buffer_size={buffer.buffer_size} rows of n_envs={buffer.n_envs}: "
            f"{buffer.buffer_size * buffer.n_envs} transitions)"
        )
    if n_experiences % buffer.n_envs:
        raise ValueError(
            f"experience transfer: the target's buffer stores rows of n_envs={buffer.n_envs} "
            f"transitions; n_experiences={n_experiences} must be a multiple of it"
        )
    return buffer


def insert_experiences(buffer: ReplayBuffer, experiences: Experiences) -> None:
    """Append ``experiences`` to ``buffer`` with SB3's ``extend`` (rows of ``n_envs``)."""
    k = buffer.n_envs
    rows = len(experiences) // k

    def rows_of(array: np.ndarray) -> np.ndarray:
        return array.reshape(rows, k, *array.shape[1:])

    slots = np.ones(len(experiences), np.int64) if experiences.slots is None else experiences.slots
    infos = [
        [{"TimeLimit.truncated": bool(t), "slots": int(k)} for t, k in zip(row, ks, strict=True)]
        for row, ks in zip(rows_of(experiences.timeouts), rows_of(slots), strict=True)
    ]
    buffer.extend(
        rows_of(experiences.observations),
        rows_of(experiences.next_observations),
        rows_of(experiences.actions),
        rows_of(experiences.rewards),
        rows_of(experiences.dones),
        infos,
    )
    if getattr(buffer, "n_steps", 1) > 1:
        # An n-step buffer that chains stored rows (SemiMDPReplayBuffer; SB3's NStepReplayBuffer
        # is refused): transferred rows are not consecutive in time, so every one ends a chain.
        # Marking a not-done row truncated changes nothing for one-step samples.
        inserted = (buffer.pos - rows + np.arange(rows)) % buffer.buffer_size
        cut = np.logical_or(buffer.timeouts[inserted], np.logical_not(buffer.dones[inserted]))
        buffer.timeouts[inserted] = cut


class TransferCallback(BaseCallback):
    """Transfer knowledge of a source UAV to the model being trained (D3QL-TL).

    :param source: the source model, a live SB3 model or the path of a saved ``.zip``; needed
        by ``"policy"`` and ``"hybrid"``. A live model with a replay buffer also serves as the
        experience source when ``experiences`` is ``None``.
    :param mode: ``"experience"``, ``"policy"`` or ``"hybrid"``.
    :param experiences: the experiences to transfer, any format of
        :func:`~sb3_d3ql.transfer.experiences.load_experiences` (a model, a replay buffer, a
        ``.pkl`` saved buffer, a ``.npz`` experience file, or a list of these).
    :param n_experiences: how many to transfer (``None``: every one the selector keeps).
    :param selector: which are eligible: an
        :class:`~sb3_d3ql.transfer.selection.ExperienceSelector` (e.g.
        ``NearStationSelector(radius=10)``), a predicate ``Experiences -> bool array``, or
        ``None`` (all; uniform choice).
    :param seed: seed of the uniform choice among eligible experiences.
    :param verbose: 1 prints what was transferred.

    After training started: ``n_transferred`` (experiences), ``selected_indices`` (their
    indices in the loaded source experiences), ``buffer_positions`` (the buffer rows they fill)
    and ``policy_transferred``. A policy or hybrid transfer between two learners that center
    their rewards (``reward_centering``) also gives the target the source's
    ``average_reward``, the rate its Q-values are relative to (``rate_transferred``).
    """

    def __init__(
        self,
        source: Any = None,
        mode: TransferMode = "experience",
        experiences: ExperienceSource | None = None,
        n_experiences: int | None = None,
        selector: ExperienceSelector | Predicate | None = None,
        seed: int | None = 0,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        if experiences is None and mode != "policy" and hasattr(source, "replay_buffer"):
            experiences = source
        if mode in ("policy", "hybrid") and source is None:
            raise ValueError(f"mode={mode!r} needs a source model (source=None)")
        if mode in ("experience", "hybrid") and experiences is None:
            raise ValueError(
                f"mode={mode!r} needs experiences (experiences=None and source has no "
                "replay_buffer)"
            )
        if n_experiences is not None and (
            isinstance(n_experiences, bool)
            or not isinstance(n_experiences, (int, np.integer))
            or n_experiences < 1
        ):
            raise ValueError(
                f"n_experiences must be an integer >= 1 or None, got {n_experiences!r}"
            )
        self.source = source
        self.mode = mode
        self.experiences = experiences
        self.n_experiences = n_experiences
        self.selector = selector
        self.seed = seed
        self.n_transferred = 0
        self.selected_indices: np.ndarray | None = None
        self.buffer_positions: np.ndarray | None = None
        self.policy_transferred = False
        self.rate_transferred = False
        self._applied_to: Any = None

    def _on_training_start(self) -> None:
        if self._applied_to is self.model:
            return
        model = self.model
        # Check everything first: a refused transfer leaves the model untouched.
        policy_state = None
        if self.mode in ("policy", "hybrid"):
            loaded, policy_state = policy_transfer_state(self.source, model)
        selected = None
        if self.mode in ("experience", "hybrid"):
            experiences = load_experiences(self.experiences)
            check_experiences(experiences, model)
            check_decision_format(experiences, model)
            indices = select_experiences(experiences, self.n_experiences, self.selector, self.seed)
            buffer = check_target_buffer(getattr(model, "replay_buffer", None), len(indices))
            selected = experiences.subset(indices)
        # Apply.
        if policy_state is not None:
            model.policy.load_state_dict(policy_state)
            self.policy_transferred = True
            # The Q-values are relative to the source's reward rate: a target that also
            # centers its rewards starts from that rate (see GreedyRewardRate(initial=None)).
            if loaded.average_reward is not None and getattr(model, "reward_centering", False):
                model.average_reward = loaded.average_reward
                self.rate_transferred = True
        if selected is not None:
            start = buffer.pos
            insert_experiences(buffer, selected)
            rows = len(selected) // buffer.n_envs
            self.buffer_positions = (start + np.arange(rows)) % buffer.buffer_size
            self.selected_indices = indices
            self.n_transferred = len(selected)
        self._applied_to = model
        self.logger.record("transfer/n_experiences", self.n_transferred)
        self.logger.record("transfer/policy", int(self.policy_transferred))
        if self.rate_transferred:
            self.logger.record("transfer/average_reward", model.average_reward)
        if self.verbose:
            print(
                f"TransferCallback({self.mode}): policy "
                f"{'copied' if self.policy_transferred else 'not copied'}, "
                f"{self.n_transferred} experiences added to the replay buffer"
            )

    def _on_step(self) -> bool:
        return True
