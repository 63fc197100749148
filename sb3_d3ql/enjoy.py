"""``sb3-d3ql enjoy`` / ``python -m sb3_d3ql.enjoy``: rl-zoo3's own enjoy script, with D3QL.

``rl_zoo3.enjoy.enjoy()`` itself, called after :func:`sb3_d3ql.zoo.register`; every rl-zoo3
flag keeps its meaning (``python -m rl_zoo3.enjoy -h``). One default differs: ``--folder``
is ``logs`` (where ``sb3-d3ql train`` saves) instead of the zoo's ``rl-trained-agents``, whose
absence makes the zoo try to download from the Hugging Face Hub.
"""

from __future__ import annotations

import sys

from sb3_d3ql import zoo

#: ``--folder`` used when none is given: the default ``--log-folder`` of ``sb3-d3ql train``.
DEFAULT_FOLDER = "logs"


def zoo_argv(argv: list[str]) -> list[str]:
    """The rl-zoo3 enjoy command line for ``argv``: ``argv`` plus ``--folder logs`` if absent."""
    if any(arg in ("-f", "--folder") or arg.startswith("--folder=") for arg in argv):
        return list(argv)
    return [*argv, "--folder", DEFAULT_FOLDER]


def main(argv: list[str] | None = None) -> int:
    """Run rl-zoo3's ``enjoy()`` on ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    zoo.register()
    import rl_zoo3.enjoy

    saved_argv = sys.argv
    sys.argv = ["sb3-d3ql enjoy", *zoo_argv(argv)]
    try:
        rl_zoo3.enjoy.enjoy()
    finally:
        sys.argv = saved_argv
    return 0


if __name__ == "__main__":
    sys.exit(main())
