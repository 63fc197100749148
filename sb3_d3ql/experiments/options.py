"""Command-line options shared by the experiment commands and the benchmarks."""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sb3_d3ql import zoo

#: The seeds accepted: ``numpy.random.seed`` (which SB3's ``set_random_seed`` calls) takes
#: ``0 <= seed < 2**32``.
SEED_RANGE = (0, 2**32 - 1)

#: The exit codes of the grid commands (``reproduce``, ``transfer``), for their ``--help``.
EXIT_CODES = (
    "Exit code 0 when every run of the command has a result; 1 when runs are pending (a run "
    "failed, or with a shared --storage another process still runs it; rerun the command to "
    "resume); 2 for bad arguments."
)
#: Spellings of the worker-count flag that other tools use; each is refused with its name.
OTHER_N_JOBS_SPELLINGS = ("--workers", "--jobs", "-j")


class _Refused(argparse.Action):
    def __call__(self, parser: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> None:
        parser.error(f"{self.option_strings[0]} is spelled --n-jobs here")


def int_in_range(minimum: int, maximum: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer ``>= minimum`` (and ``<= maximum`` if given); anything
    else ends with argparse's one-line error naming the flag and the accepted range."""
    accepted = f">= {minimum}" if maximum is None else f"in [{minimum}, {maximum}]"

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be an integer {accepted}, got {text!r}"
            ) from None
        if value < minimum or (maximum is not None and value > maximum):
            raise argparse.ArgumentTypeError(f"must be an integer {accepted}, got {value}")
        return value

    return convert


#: The argparse ``type`` of a ``--seed`` flag: an integer in :data:`SEED_RANGE`.
seed_type = int_in_range(*SEED_RANGE)


def check_unique_seeds(parser: argparse.ArgumentParser, seeds: list[int] | None) -> None:
    """Refuse (``parser.error``, exit 2) a ``--seeds`` list that names a seed twice: the same
    run twice, which a grid holds once."""
    if seeds:
        repeated = sorted({s for s in seeds if seeds.count(s) > 1})
        if repeated:
            parser.error(f"--seeds: each seed once, got {' '.join(map(str, seeds))} "
                         f"({' '.join(map(str, repeated))} repeated)")  # fmt: skip


def check_config_dir(parser: argparse.ArgumentParser) -> None:
    """Refuse (``parser.error``, exit 2) a ``$SB3_D3QL_ZOO_CONFIGS`` that names no folder."""
    try:
        zoo.check_config_dir()
    except ValueError as error:
        parser.error(str(error))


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
    parser.add_argument(
        "--n-jobs", type=int_in_range(1), default=default, help=help or "processes on this machine"
    )
    for spelling in OTHER_N_JOBS_SPELLINGS:
        parser.add_argument(spelling, action=_Refused, nargs="?", help=argparse.SUPPRESS)
