"""Command-line options shared by the experiment commands and the benchmarks."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

#: Spellings of the worker-count flag that other tools use; each is refused with its name.
OTHER_N_JOBS_SPELLINGS = ("--workers", "--jobs", "-j")


class _Refused(argparse.Action):
    def __call__(self, parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
        parser.error(f"{self.option_strings[0]} is spelled --n-jobs here")


def check_output(parser: argparse.ArgumentParser, out: Path, storage: str | None) -> None:
    """End with a one-line ``parser.error`` if ``out`` cannot hold results (it is made if
    absent) or ``storage`` is an unusable URL, before any run starts."""
    from sb3_d3ql.zoo.tuning import check_storage_url

    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".write-check-"):
            pass
    except OSError as error:
        parser.error(f"--out {out}: cannot write there ({error.strerror or error})")
    if storage is not None:
        try:
            check_storage_url(storage)
        except ValueError as error:
            parser.error(str(error))


def add_n_jobs(parser: argparse.ArgumentParser, default: int = 1, help: str = "") -> None:
    """Add ``--n-jobs N`` (an integer >= 1: processes on this machine) to ``parser``, and
    refuse :data:`OTHER_N_JOBS_SPELLINGS` with a message naming ``--n-jobs``."""

    def positive(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
        return value

    parser.add_argument(
        "--n-jobs", type=positive, default=default, help=help or "processes on this machine"
    )
    for spelling in OTHER_N_JOBS_SPELLINGS:
        parser.add_argument(spelling, action=_Refused, nargs="?", help=argparse.SUPPRESS)
