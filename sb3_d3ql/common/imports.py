"""Objects named by ``"module:attribute"`` strings (saved formats, algorithm tables)."""

from __future__ import annotations

import importlib
from typing import Any


def import_object(target: str) -> Any:
    """The object ``attribute`` of ``module`` for ``target = "module:attribute"``."""
    module, sep, name = target.partition(":")
    if not sep or not module or not name:
        raise ValueError(f"expected 'module:attribute', got {target!r}")
    return getattr(importlib.import_module(module), name)
