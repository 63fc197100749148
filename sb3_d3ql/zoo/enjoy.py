"""``sb3-d3ql enjoy`` / ``python -m sb3_d3ql.zoo.enjoy``: rl-zoo3's own enjoy script, with D3QL.

``rl_zoo3.enjoy.enjoy()`` itself, called after :func:`sb3_d3ql.zoo.register`; every rl-zoo3
flag keeps its meaning (``python -m rl_zoo3.enjoy -h``). One default differs: ``--folder``
is ``logs`` (where ``sb3-d3ql train`` saves) instead of the zoo's ``rl-trained-agents``, whose
absence makes the zoo try to download from the Hugging Face Hub.

rl-zoo3 2.9's ``enjoy`` module imports its Hub downloader, which needs ``requests`` (not a
declared dependency of rl-zoo3). Without ``requests``, :func:`main` gives the zoo a downloader
that raises a clear error instead, so enjoying a local model works offline.

A model trained on decisions (``envs.wrappers.DecisionWrapper`` in its ``env_wrapper``) is run
on the plain per-slot env, where its ``predict`` replays each decision slot by slot.
"""

from __future__ import annotations

import sys
import types
from typing import Any

from sb3_d3ql import zoo

#: ``--folder`` used when none is given: the default ``--log-folder`` of ``sb3-d3ql train``.
DEFAULT_FOLDER = "logs"


def zoo_argv(argv: list[str]) -> list[str]:
    """The rl-zoo3 enjoy command line for ``argv``: ``argv`` plus ``--folder logs`` if absent."""
    if any(arg in ("-f", "--folder") or arg.startswith("--folder=") for arg in argv):
        return list(argv)
    return [*argv, "--folder", DEFAULT_FOLDER]


def _offline_hub_downloader() -> None:
    """Install a stand-in ``rl_zoo3.load_from_hub`` if the real one cannot be imported."""
    try:
        import rl_zoo3.load_from_hub  # noqa: F401
    except ModuleNotFoundError as error:
        missing = error.name

        def download_from_hub(*args: Any, **kwargs: Any) -> None:
            raise FileNotFoundError(
                "no trained agent in --folder, and downloading one from the Hugging Face Hub "
                f"needs the missing module {missing!r}; train one first (sb3-d3ql train) or "
                "pass --folder"
            )

        stub = types.ModuleType("rl_zoo3.load_from_hub")
        stub.download_from_hub = download_from_hub  # type: ignore[attr-defined]
        sys.modules["rl_zoo3.load_from_hub"] = stub


def check_argv(argv: list[str]) -> None:
    """Refuse what rl-zoo3's enjoy would answer with a traceback: an unknown algorithm or env
    id, and rendering (no ``--no-render``) without pygame, which Gymnasium's human rendering
    of the UAV env's frames needs (``ValueError`` naming the flag)."""
    import argparse
    import importlib.util

    from sb3_d3ql.zoo.train import check_algo_env

    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    parser.add_argument("--algo", default="ppo")
    parser.add_argument("--env", default="CartPole-v1")
    parser.add_argument("--no-render", action="store_true")
    args, _ = parser.parse_known_args(argv)
    check_algo_env(args.algo, args.env, prefix="--")
    if not args.no_render and importlib.util.find_spec("pygame") is None:
        raise ValueError(
            "rendering needs pygame (pip install pygame); pass --no-render to run without it"
        )


def main(argv: list[str] | None = None) -> int:
    """Run rl-zoo3's ``enjoy()`` on ``argv`` (default ``sys.argv[1:]``); returns the exit code
    (2 with a one-line message for bad input or no trained agent in ``--folder``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    zoo.register()
    if not any(arg in ("-h", "--help") for arg in argv):
        try:
            check_argv(argv)
        except ValueError as error:
            print(f"sb3-d3ql enjoy: error: {error}", file=sys.stderr)
            return 2
    _offline_hub_downloader()
    import rl_zoo3.enjoy
    import rl_zoo3.utils

    get_wrapper_class = rl_zoo3.utils.get_wrapper_class

    def per_slot_wrapper_class(hyperparams: dict[str, Any], key: str = "env_wrapper") -> Any:
        return get_wrapper_class(zoo.per_slot_hyperparams(hyperparams), key)

    saved_argv = sys.argv
    sys.argv = ["sb3-d3ql enjoy", *zoo_argv(argv)]
    rl_zoo3.utils.get_wrapper_class = per_slot_wrapper_class
    try:
        rl_zoo3.enjoy.enjoy()
    except (AssertionError, FileNotFoundError, ValueError) as error:
        # rl-zoo3 asserts that the log folder exists and raises ValueError for no model.
        print(f"sb3-d3ql enjoy: error: {error}", file=sys.stderr)
        return 2
    finally:
        sys.argv, rl_zoo3.utils.get_wrapper_class = saved_argv, get_wrapper_class
    return 0


if __name__ == "__main__":
    sys.exit(main())
