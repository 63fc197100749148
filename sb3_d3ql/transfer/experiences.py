"""Transferable experiences: one loader for every format, and the ``.npz`` export.

An *experience* is one transition ``<s, a, r, s'>`` of the paper (Section IV-C), stored with the
two flags SB3's replay buffer keeps: ``done`` (the episode ended) and ``timeout`` (it ended only
because of a time limit, so ``s'`` is not terminal).

Formats read by :func:`load_experiences`:

- a live SB3 off-policy model (anything with a ``replay_buffer``);
- an SB3 :class:`~stable_baselines3.common.buffers.ReplayBuffer` object;
- a replay buffer saved with ``model.save_replay_buffer(path)`` (a ``.pkl`` file);
- an experience file written by :func:`export_experiences` (a ``.npz`` file, see below);
- an :class:`Experiences` object; or a list/tuple of any of these (concatenated in order).

The experience file is an uncompressed NumPy ``.npz`` archive (read with
``np.load(path, allow_pickle=False)``) holding, for ``n`` experiences:

=====================  ====================  ==========================================
key                    shape, dtype          meaning
=====================  ====================  ==========================================
``observations``       ``(n, *obs_shape)``   ``s`` (UAV: ``(x/100, y/100, e/E)``)
``actions``            ``(n, *act_shape)``   ``a`` (``Discrete``: ``(n,)`` integers)
``rewards``            ``(n,)`` float32      ``r``
``next_observations``  ``(n, *obs_shape)``   ``s'``
``dones``              ``(n,)`` bool         the episode ended after this transition
``timeouts``           ``(n,)`` bool         ... only because of a time limit
``format_version``     ``()`` int64          :data:`FORMAT_VERSION`
=====================  ====================  ==========================================

``decision_format`` (``()`` string, JSON), when present, records how the source's steps were
decisions (the ``decision_format`` of a decision-level env such as
:class:`envs.wrappers.DecisionWrapper`: gamma, reward offset, segment or hold, zone ends);
with ``slots`` (``(n,)`` int64, slots each transition lasted). Without it the experiences
are per-step.

Optional keys record the source's spaces when they are a ``Box`` observation space
(``observation_low``, ``observation_high``: ``obs_shape`` arrays) and a ``Discrete`` action
space (``action_n``, ``action_start``: ``()`` int64); the transfer checks them against the
target's spaces.
"""

from __future__ import annotations

import io
import json
import os
import pathlib
import zipfile
from collections.abc import Sequence
from typing import Any, Union

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.save_util import load_from_pkl

from sb3_d3ql.common.files import atomic_write_bytes
from sb3_d3ql.transfer.selection import select_experiences
from sb3_d3ql.transfer.transitions import FIELDS, Experiences

#: Version of the ``.npz`` experience-file layout written by :func:`export_experiences`.
FORMAT_VERSION = 1

ExperienceSource = Union[
    "Experiences", ReplayBuffer, str, os.PathLike, Any, Sequence["ExperienceSource"]
]


def experiences_from_buffer(buffer: ReplayBuffer) -> Experiences:
    """The valid transitions of an SB3 replay buffer, oldest first.

    Rows are time-major: ``(t0, env 0), (t0, env 1), ..., (t1, env 0), ...``. A buffer with
    ``optimize_memory_usage=True`` (next observations stored in the next row) is read the way
    SB3 samples it: when full, the row at ``pos`` is not a valid transition and is left out.
    """
    if isinstance(buffer, DictReplayBuffer):
        raise ValueError(
            "experiences: dict observation spaces (DictReplayBuffer) are not supported; "
            "accepted: a ReplayBuffer with a Box or Discrete observation space"
        )
    if not isinstance(buffer, ReplayBuffer):
        raise ValueError(f"experiences: expected an SB3 ReplayBuffer, got {type(buffer).__name__}")
    if not buffer.full and buffer.pos == 0:
        raise ValueError(
            "experiences: the replay buffer holds no transitions (a model loaded from a .zip "
            "has an empty buffer: save it with model.save_replay_buffer(path) and pass that "
            "file as experiences)"
        )
    size = buffer.buffer_size
    if buffer.full:
        start = buffer.pos + 1 if buffer.optimize_memory_usage else buffer.pos
        rows = (start + np.arange(size - (start - buffer.pos))) % size
    else:
        rows = np.arange(buffer.pos)
    if buffer.optimize_memory_usage:
        next_obs = buffer.observations[(rows + 1) % size]
    else:
        next_obs = buffer.next_observations[rows]
    n_envs = buffer.n_envs

    def flat(array: np.ndarray) -> np.ndarray:
        return array.reshape(len(rows) * n_envs, *array.shape[2:])

    actions = flat(buffer.actions[rows])
    if isinstance(buffer.action_space, spaces.Discrete):
        actions = actions.reshape(-1)
    timeouts = buffer.timeouts[rows] if buffer.handle_timeout_termination else None
    return Experiences(
        observations=flat(buffer.observations[rows]).copy(),
        actions=actions.copy(),
        rewards=flat(buffer.rewards[rows]).astype(np.float32),
        next_observations=flat(next_obs).copy(),
        dones=flat(buffer.dones[rows]).astype(bool),
        timeouts=(
            np.zeros(len(rows) * n_envs, bool) if timeouts is None else flat(timeouts).astype(bool)
        ),
        observation_space=buffer.observation_space,
        action_space=buffer.action_space,
        slots=flat(buffer.slots[rows]).astype(np.int64) if hasattr(buffer, "slots") else None,
        decision_format=getattr(buffer, "decision_format", None),
    )


def load_experiences(source: ExperienceSource) -> Experiences:
    """Read experiences from any supported format (see the module docstring).

    Files are only read, never modified.

    :param source: a model with a ``replay_buffer``, a ``ReplayBuffer``, a path to a
        ``.pkl`` (saved replay buffer) or ``.npz`` (experience file), an :class:`Experiences`,
        or a list/tuple of these.
    """
    if isinstance(source, Experiences):
        return source
    if isinstance(source, ReplayBuffer):
        return experiences_from_buffer(source)
    if isinstance(source, (str, os.PathLike)):
        return _load_file(pathlib.Path(source))
    if isinstance(source, (list, tuple)):
        return Experiences.concatenate([load_experiences(s) for s in source])
    buffer = getattr(source, "replay_buffer", None)
    if buffer is not None:
        return experiences_from_buffer(buffer)
    raise ValueError(
        f"experiences: cannot read {type(source).__name__}; accepted: a model with a "
        "replay_buffer, a ReplayBuffer, a .pkl saved replay buffer, a .npz experience file, "
        "an Experiences object, or a list of these"
    )


def _load_file(path: pathlib.Path) -> Experiences:
    if not path.is_file() and path.with_name(path.name + ".pkl").is_file():
        path = path.with_name(path.name + ".pkl")  # as SB3's save/load_replay_buffer name it
    if not path.is_file():
        tried = f" (nor {str(path) + '.pkl'!r})" if path.suffix != ".pkl" else ""
        raise FileNotFoundError(f"experiences: no such file {str(path)!r}{tried}")
    if path.suffix == ".npz":
        try:
            return _read_npz(path)
        except (zipfile.BadZipFile, EOFError, OSError) as error:  # a truncated or other file
            raise ValueError(
                f"experiences: {str(path)!r} is not a readable .npz experience file "
                f"({type(error).__name__}: {error})"
            ) from None
    if path.suffix == ".pkl":
        return experiences_from_buffer(load_from_pkl(path))
    raise ValueError(
        f"experiences: unknown file type {path.suffix!r} of {str(path)!r}; accepted: "
        "'.pkl' (model.save_replay_buffer) or '.npz' (export_experiences)"
    )


def _spaces_to_npz(experiences: Experiences) -> dict[str, np.ndarray]:
    """The optional space arrays: a ``Box`` observation space and a ``Discrete`` action space."""
    out = {}
    if isinstance(experiences.observation_space, spaces.Box):
        out["observation_low"] = experiences.observation_space.low
        out["observation_high"] = experiences.observation_space.high
    if isinstance(experiences.action_space, spaces.Discrete):
        out["action_n"] = np.int64(experiences.action_space.n)
        out["action_start"] = np.int64(experiences.action_space.start)
    return out


def _spaces_from_npz(data: Any) -> dict[str, spaces.Space | None]:
    obs_space = act_space = None
    if "observation_low" in data and "observation_high" in data:
        low = data["observation_low"]
        obs_space = spaces.Box(low, data["observation_high"], dtype=low.dtype)
    if "action_n" in data:
        start = int(data["action_start"]) if "action_start" in data else 0
        act_space = spaces.Discrete(int(data["action_n"]), start=start)
    return {"observation_space": obs_space, "action_space": act_space}


def save_experiences(experiences: Experiences, path: str | os.PathLike) -> pathlib.Path:
    """Write ``experiences`` to the ``.npz`` experience file ``path``, atomically.

    The archive is written to a temporary file in the same directory, then renamed over
    ``path``: an interrupted call leaves any existing file at ``path`` intact.
    """
    path = pathlib.Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"path must end in '.npz', got {str(path)!r}")
    buffer = io.BytesIO()
    np.savez(
        buffer,
        format_version=np.int64(FORMAT_VERSION),
        **{name: getattr(experiences, name) for name in FIELDS},
        **_spaces_to_npz(experiences),
        **({} if experiences.slots is None else {"slots": experiences.slots}),
        **(
            {}
            if experiences.decision_format is None
            else {"decision_format": np.str_(json.dumps(experiences.decision_format))}
        ),
    )
    atomic_write_bytes(path, buffer.getvalue())
    return path


def export_experiences(
    source: ExperienceSource,
    path: str | os.PathLike,
    n_experiences: int | None = None,
    selector: Any = None,
    seed: int | None = 0,
) -> pathlib.Path:
    """Select experiences of ``source`` and write them to the experience file ``path`` (.npz).

    :param source: any format :func:`load_experiences` reads.
    :param path: destination, ending in ``.npz``; written atomically.
    :param n_experiences: how many to keep (``None``: all the selector keeps).
    :param selector: an :class:`~sb3_d3ql.transfer.selection.ExperienceSelector`, a predicate
        (see :func:`~sb3_d3ql.transfer.selection.as_selector`) or ``None`` (uniform).
    :param seed: seed of the random choice among the kept experiences.
    :return: the path written.
    """
    experiences = load_experiences(source)
    selected = select_experiences(experiences, n_experiences, selector, seed)
    return save_experiences(experiences.subset(selected), path)


def _read_npz(path: pathlib.Path) -> Experiences:
    """The experiences of an :func:`export_experiences` file (``.npz``)."""
    with np.load(path, allow_pickle=False) as data:
        missing = [name for name in FIELDS if name not in data]
        if missing:
            raise ValueError(
                f"experiences: {str(path)!r} is not an experience file (missing {missing}); "
                f"expected the arrays {list(FIELDS)}"
            )
        version = int(data["format_version"]) if "format_version" in data else 1
        if version > FORMAT_VERSION:
            raise ValueError(
                f"experiences: {str(path)!r} has format_version {version}; this version "
                f"reads format_version <= {FORMAT_VERSION}"
            )
        return Experiences(
            *(data[name] for name in FIELDS),
            **_spaces_from_npz(data),
            slots=data.get("slots"),
            decision_format=(
                json.loads(str(data["decision_format"])) if "decision_format" in data else None
            ),
        )
