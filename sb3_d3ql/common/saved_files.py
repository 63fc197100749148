"""Which algorithm saved an SB3 ``.zip``: a clear error before SB3's ``load`` builds the wrong
model from another algorithm's file; and :class:`SavedFilesMixin`, the ``save``/``load`` pair
that writes a model atomically and reads only its own algorithm's files."""

from __future__ import annotations

import base64
import contextlib
import importlib
import io
import json
import pathlib
import zipfile
from typing import Any, ClassVar, TypeVar

import cloudpickle
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.type_aliases import GymEnv

from sb3_d3ql.common.files import save_atomically

SelfSaved = TypeVar("SelfSaved", bound=BaseAlgorithm)


class SavedFilesMixin:
    """SB3's ``save`` and ``load`` for an algorithm (list the mixin before the SB3 base class):
    ``save`` writes a file path atomically (:func:`~sb3_d3ql.common.files.save_atomically`),
    so a crash or a failing call never leaves a half-written file over an earlier save, and
    ``load`` refuses, with a ``ValueError`` from :func:`check_saved_by`, a file that another
    algorithm saved.

    A subclass sets :attr:`saved_by_marker` or :attr:`saved_by_policy_module` (or both): what
    :func:`check_saved_by` recognises its files by.
    """

    #: A parameter every file of the algorithm records in its ``data``.
    saved_by_marker: ClassVar[str | None] = None
    #: The module of the policy class every file of the algorithm has.
    saved_by_policy_module: ClassVar[str | None] = None

    def save(
        self,
        path: str | pathlib.Path | io.BufferedIOBase,
        exclude: Any = None,
        include: Any = None,
    ) -> None:
        """SB3's ``save`` (same parameters), written atomically to a file path (``.zip`` added
        to a path without suffix, as SB3 adds it)."""
        save_atomically(
            path,
            ".zip",
            lambda target: super(SavedFilesMixin, self).save(  # type: ignore[misc]
                target, exclude, include
            ),
        )

    @classmethod
    def load(
        cls: type[SelfSaved],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfSaved:
        """SB3's ``load`` (same parameters) for a file this algorithm (or a subclass) saved;
        another algorithm's file is a ``ValueError`` that names what it holds and the class to
        load it with."""
        check_saved_by(
            path,
            cls,
            marker=cls.saved_by_marker,  # type: ignore[attr-defined]
            policy_module=cls.saved_by_policy_module,  # type: ignore[attr-defined]
        )
        return super().load(  # type: ignore[misc]
            path,
            env=env,
            device=device,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
            force_reset=force_reset,
            **kwargs,
        )


def check_saved_by(
    path: str | pathlib.Path | io.BufferedIOBase,
    algorithm: type[BaseAlgorithm],
    marker: str | None = None,
    policy_module: str | None = None,
) -> None:
    """Raise ``ValueError`` if the SB3 file ``path`` was not saved by ``algorithm`` (or a
    subclass of it).

    Every file of ``algorithm`` records the parameter ``marker`` in its ``data``, or has a
    policy class from the module ``policy_module``; any other file is named by its policy class
    and the algorithm whose ``policy_aliases`` hold it (or which its policy's package defines).
    A file that is there but is no SB3 archive (truncated, corrupted) is a ``ValueError`` too;
    one that cannot be opened is left to SB3's ``load`` and its errors.
    """
    try:
        if isinstance(path, (str, pathlib.Path)):
            with open_path(path, "r", verbose=0, suffix="zip") as file:
                data = _zip_data(file)
        else:  # (ZipFile finds its entries wherever the file's position is)
            data = _zip_data(path)
    except (zipfile.BadZipFile, KeyError, EOFError, ValueError) as error:
        # A file that is there but is no SB3 archive: truncated, or not a model at all.
        raise ValueError(
            f"{algorithm.__name__}.load: {getattr(path, 'name', path)} is not a readable SB3 "
            f"model file (truncated or corrupted? {type(error).__name__}: {error})"
        ) from None
    except Exception:  # no such file, no permission: SB3's load says why
        return
    if marker is not None and marker in data:
        return
    policy = data.get("policy_class")
    module = policy.get("__module__", "") if isinstance(policy, dict) else ""
    if policy_module is not None and module == policy_module:
        return
    policy_class: Any = None
    with contextlib.suppress(Exception):
        policy_class = cloudpickle.loads(base64.b64decode(policy[":serialized:"].encode()))
    name = getattr(policy_class, "__qualname__", "?")
    algorithms = _algorithms_of(policy_class, module, algorithm)
    holds = " or ".join(algorithms) if algorithms else "another algorithm's"
    use = " or ".join(f"{a}.load" for a in algorithms) or "the algorithm that saved it"
    raise ValueError(
        f"{algorithm.__name__}.load: {getattr(path, 'name', path)} holds a {holds} model "
        f"(policy {module}.{name}), not a {algorithm.__name__} one: load it with {use}"
    )


def _zip_data(file: Any) -> dict[str, Any]:
    """The JSON ``data`` entry of an SB3 ``.zip`` (not deserialized)."""
    with zipfile.ZipFile(file) as archive:
        return json.loads(archive.read("data"))


def _algorithms_of(policy_class: Any, module: str, algorithm: type[BaseAlgorithm]) -> list[str]:
    """Names (``package.Class``) of the algorithms other than ``algorithm`` (and its
    subclasses) that use ``policy_class``: those of its
    top-level package whose ``policy_aliases`` hold it, else the algorithms that the package
    of its module (``module`` minus the last part) defines."""
    top, _, _ = module.partition(".")
    package = module.rpartition(".")[0]
    found: list[str] = []
    for name, aliases_only in ((top, True), (package, False)):
        try:
            namespace = vars(importlib.import_module(name)) if name else {}
        except ImportError:
            continue
        found = sorted(
            f"{top}.{attribute}"
            for attribute, obj in namespace.items()
            if isinstance(obj, type)
            and issubclass(obj, BaseAlgorithm)
            and not issubclass(obj, algorithm)
            and (not aliases_only or policy_class in obj.policy_aliases.values())
        )
        if found:
            break
    return found
