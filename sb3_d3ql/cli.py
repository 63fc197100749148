"""The ``sb3-d3ql`` command: one subcommand per job, each delegating to its own module."""

from __future__ import annotations

import importlib
import os
import sys
from importlib import metadata

#: subcommand -> ("module:function", one-line help). Each function takes ``argv`` (a list).
COMMANDS: dict[str, tuple[str, str]] = {
    "evaluate": (
        "sb3_d3ql.experiments.compare:evaluate_main",
        "train, solve, compare every policy (main job)",
    ),
    "baselines": (
        "sb3_d3ql.experiments.compare:baselines_main",
        "fixed-speed baselines on a scenario",
    ),
    "transfer": ("sb3_d3ql.experiments.transfer:main", "transfer-learning scenarios 1 and 2"),
    "train": (
        "sb3_d3ql.zoo.train:main",
        "rl-zoo3 train (and -optimize) with d3ql and the UAV envs",
    ),
    "reproduce": ("sb3_d3ql.experiments.reproduce:main", "Section V figures as CSV/PNG/Markdown"),
    "enjoy": ("sb3_d3ql.zoo.enjoy:main", "rl-zoo3 enjoy with d3ql and the UAV envs"),
    "solve": ("envs.solver:main", "exact optimum of a scenario by dynamic programming"),
}


#: What a rerun of a command that Ctrl-C stopped does, said after "interrupted (Ctrl-C)".
RESUMES = {
    name: "; the runs done are kept in OUT, and the same command resumes the rest"
    for name in ("reproduce", "transfer")
}


def version() -> str:
    """The installed version of the distribution ``sb3-d3ql`` (its package metadata)."""
    try:
        return metadata.version("sb3-d3ql")
    except metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
        return "unknown"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script ``sb3-d3ql``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-V", "--version"):
        print(f"sb3-d3ql {version()}")
        return 0
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: sb3-d3ql COMMAND [ARGS...] | --version\n\ncommands:")
        for name, (_, help_) in COMMANDS.items():
            print(f"  {name:<12} {help_}")
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(
            f"sb3-d3ql: unknown command {name!r}; accepted: {', '.join(COMMANDS)}", file=sys.stderr
        )
        return 2
    module, func = COMMANDS[name][0].split(":")
    try:
        result = getattr(importlib.import_module(module), func)(rest)
    except KeyboardInterrupt:
        resume = RESUMES.get(name, "")
        print(f"sb3-d3ql {name}: interrupted (Ctrl-C){resume}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of the output went away (``sb3-d3ql train --help | head``): stop quietly,
        # with nothing more written to the closed pipe (Python's documented recipe).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
