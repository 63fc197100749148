"""Atomic file writes: a file is replaced whole or not at all.

Every result, model, curve, table and plot the package writes goes through
:func:`atomic_write_bytes` (or :func:`atomic_write_text`), so a reader, a rerun or a resumed
grid never sees half a file.
"""

from __future__ import annotations

import io
import os
import pathlib
import tempfile
from collections.abc import Callable
from typing import Any


def _default_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


#: Mode of the files written: what ``open()`` would give them under the process's umask
#: (read once, at import; ``mkstemp`` alone would make them 0600).
FILE_MODE = _default_file_mode()


def atomic_write_bytes(
    path: str | os.PathLike[str], data: bytes | memoryview, *, overwrite: bool = True
) -> bool:
    """Write ``data`` to ``path`` atomically; its directory is created if missing.

    The bytes go to a temporary file ``.<name>.<random>.tmp`` in the directory of ``path``,
    which is flushed, fsynced, given the mode :data:`FILE_MODE` and then renamed over ``path``
    (:func:`os.replace`), or, with ``overwrite=False``, hard-linked to ``path``, which fails
    if ``path`` exists: the file already there is kept ("first write wins").

    What a failure leaves:

    - an exception (a failed write, a full disk, ``KeyboardInterrupt``...): ``path`` is
      untouched (its old content, or still absent) and the temporary file is removed;
    - a crash of the process or of the machine: ``path`` holds either its old content (or is
      absent) or the complete new content, never a part of it; only a stray temporary file,
      hidden and ending in ``.tmp``, may remain next to it. Once the call has returned, the
      new content survives a power loss (the file and, where supported, the directory are
      fsynced).

    :param path: the destination.
    :param data: the complete new content.
    :param overwrite: replace an existing file (``True``) or keep it (``False``).
    :return: whether ``data`` was written (``False`` only with ``overwrite=False`` when
        ``path`` already existed).
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, FILE_MODE)
        if overwrite:
            os.replace(tmp, path)
        else:
            try:
                os.link(tmp, path)
            except FileExistsError:
                return False
        _fsync_directory(path.parent)
        return True
    finally:
        # After os.replace the temporary name is gone; after os.link (or a failure) it is
        # still there.
        if os.path.lexists(tmp):
            os.unlink(tmp)


def atomic_write_text(
    path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8", overwrite: bool = True
) -> bool:
    """Write ``text`` to ``path`` atomically: :func:`atomic_write_bytes` of the encoded text.

    The text is written as given, without newline translation (like ``open(newline="")``).
    A crash or an exception leaves ``path`` whole, as described in :func:`atomic_write_bytes`.

    :return: whether ``text`` was written (see ``overwrite`` in :func:`atomic_write_bytes`).
    """
    return atomic_write_bytes(path, text.encode(encoding), overwrite=overwrite)


def save_atomically(path: Any, suffix: str, write: Callable[[Any], None]) -> None:
    """Run ``write(target)`` for an SB3 ``save``-like call, atomically for a file path.

    ``path`` a ``str`` or path: ``write`` fills an in-memory buffer, written with
    :func:`atomic_write_bytes` to ``path`` (``suffix``, e.g. ``".zip"``, added when it has
    none, as SB3 adds it), so a crash or a failing call never leaves a half-written file over
    an earlier save. Any other ``path`` (an open file) is passed to ``write`` as it is.
    """
    if not isinstance(path, (str, os.PathLike)):
        write(path)
        return
    target = pathlib.Path(path)
    if target.suffix == "":
        target = target.with_suffix(suffix)
    buffer = io.BytesIO()
    write(buffer)
    atomic_write_bytes(target, buffer.getbuffer())  # (a view: no second copy in memory)


def _fsync_directory(directory: pathlib.Path) -> None:
    """Persist a rename in ``directory`` (best effort: not every platform can open one)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def check_log_folder(folder: str | os.PathLike, flag: str = "-f/--log-folder") -> None:
    """Refuse a log folder that cannot be made or written (``ValueError`` naming ``flag``): a
    file, or below one, or in a folder without write permission."""
    path = pathlib.Path(folder)
    existing = next(part for part in (path, *path.parents) if part.exists())
    if not existing.is_dir():
        raise ValueError(f"{flag} {folder}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {folder}: {existing} is not writable")
