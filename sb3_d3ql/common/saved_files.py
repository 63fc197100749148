"""Which algorithm saved an SB3 ``.zip``: a clear error before SB3's ``load`` builds the wrong
model from another algorithm's file."""

from __future__ import annotations

import base64
import contextlib
import importlib
import io
import json
import pathlib
import zipfile
from typing import Any

import cloudpickle
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.save_util import open_path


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
