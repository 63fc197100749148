"""Optuna side of the rl-zoo3 integration: the D3QL sampler, storage defaults, heartbeats, retries.

- :func:`sample_d3ql_params` / :func:`convert_d3ql_params` are what :func:`sb3_d3ql.zoo.register`
  puts in rl-zoo3's ``HYPERPARAMS_SAMPLER`` / ``HYPERPARAMS_CONVERTER`` under ``"d3ql"``. They
  follow the zoo's conventions (``one_minus_gamma``, ``batch_size_pow``, named ``net_arch``) by
  delegating to ``rl_zoo3.hyperparams_opt.convert_offpolicy_params``.
- :func:`sample_callback_params` / :func:`set_callback_params` / :func:`callback_params`: the
  trial parameters that are keyword arguments of the entry's callbacks (:data:`CALLBACK_PARAMS`:
  the gradient steps per slot of ``GradientStepsPerSlot``, the horizon of ``GreedyRewardRate``),
  sampled by :meth:`sb3_d3ql.zoo.train.ExperimentManager.objective`, set on each trial's
  callbacks, read back from a callback list.
- :func:`entry_policy_kwargs` / :func:`policy_kwargs_over_entry`: a D3QL trial's sampled
  ``policy_kwargs`` go over the entry's (which the trial records), in the trial and in a run of
  it (``--trial-id``).
- :func:`sample_qlearning_params` / :func:`convert_qlearning_params`: the same for ``"qlearning"``.
- :func:`default_storage` / :func:`default_study_name`: where ``sb3-d3ql train -optimize`` keeps a
  study when no ``--storage`` is given (a SQLite file in the log folder, so an interrupted study
  resumes with nothing lost).
- :func:`make_storage` / :func:`heartbeat_storages`: every RDB storage (SQLite, PostgreSQL,
  MySQL) the zoo opens gets Optuna's heartbeat and a retry callback, so the trial of a killed
  worker is marked failed and re-run with the same parameters.
"""

from __future__ import annotations

import ast
import contextlib
import json
import os
import socket
import threading
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import optuna
import sqlalchemy.exc
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from rl_zoo3.hyperparams_opt import convert_offpolicy_params

from sb3_d3ql import zoo

#: Seconds between two heartbeats of a running trial (Optuna's ``heartbeat_interval``).
DEFAULT_HEARTBEAT_INTERVAL = 60
#: Times the trial of a dead worker is re-run before it is left failed.
DEFAULT_MAX_RETRY = 3
#: Seconds SQLite waits for a lock held by another worker before failing.
SQLITE_LOCK_TIMEOUT = 60

#: Attempts at opening an RDB storage whose tables other workers are creating at the same time.
SCHEMA_ATTEMPTS = 5

#: Values sampled by :func:`sample_d3ql_params` for the categorical hyperparameters.
BUFFER_SIZES = (10_000, 50_000, 100_000, 1_000_000)
LEARNING_STARTS = (0, 1_000, 5_000, 10_000)
NET_ARCHS = ("small", "medium", "big")  # rl-zoo3's names: [64, 64], [256, 256], [400, 300]
DUELING_AGGREGATIONS = ("mean", "max")

#: Trial parameters that are a keyword argument of a callback of the entry's ``callback`` list,
#: by parameter name: ``(the callback's class name, its keyword)``. Each is also an entry
#: override (``-params gradient_steps_per_slot:0.4``, ``--trial-id``) that
#: :class:`sb3_d3ql.zoo.train.ExperimentManager` writes into that callback's arguments.
CALLBACK_PARAMS: dict[str, tuple[str, str]] = {
    "gradient_steps_per_slot": ("GradientStepsPerSlot", "per_slot"),
    "reward_rate_horizon": ("GreedyRewardRate", "horizon"),
}
#: Log-uniform range of ``gradient_steps_per_slot`` (gradient steps per training slot).
GRADIENT_STEPS_PER_SLOT = (0.05, 2.0)
#: Log-uniform integer range of ``reward_rate_horizon`` (slots).
REWARD_RATE_HORIZON = (2_000, 100_000)


#: The ``policy_kwargs`` of the entry whose trial this thread samples (see
#: :func:`entry_policy_kwargs`).
_ENTRY = threading.local()
#: The trial user attribute holding the ``policy_kwargs`` text a trial's were merged over.
ENTRY_POLICY_KWARGS_ATTR = "entry_policy_kwargs"


@contextlib.contextmanager
def entry_policy_kwargs(
    policy_kwargs: dict[str, Any] | None, text: str | dict[str, Any] | None = None
) -> Iterator[None]:
    """Within: :func:`sample_d3ql_params` merges each sampled ``policy_kwargs`` over
    ``policy_kwargs`` (the entry's, as rl-zoo3 evaluated them), so that a trial changes what it
    samples (``net_arch``, ``dueling_aggregation``) and keeps the rest of the entry's (e.g. the
    UAV entries' ``features_extractor_class``), and records ``text`` (the same as the entry
    gave it: a string for rl-zoo3 to evaluate, or a dict of literals) as the trial's
    :data:`ENTRY_POLICY_KWARGS_ATTR`, from which a run of the trial merges them the same way
    (:func:`policy_kwargs_over_entry`). Per thread: rl-zoo3's ``--n-jobs`` threads each sample
    their own trial."""
    saved = getattr(_ENTRY, "value", None)
    _ENTRY.value = (dict(policy_kwargs or {}), _as_text(text))
    try:
        yield
    finally:
        _ENTRY.value = saved


def _as_text(value: str | dict[str, Any] | None) -> str | None:
    """``value`` as a string rl-zoo3 evaluates to it (``None``: not a string or literals)."""
    if isinstance(value, str) or value is None:
        return value
    return repr(value) if _is_literal(value) else None


def _is_literal(value: Any) -> bool:
    try:
        return ast.literal_eval(repr(value)) == value
    except (ValueError, SyntaxError):
        return False


def policy_kwargs_over_entry(entry: str | None, trial: dict[str, Any]) -> str | dict[str, Any]:
    """A trial's ``policy_kwargs`` (a dict of literals, as the samplers give them) over an
    entry's ``policy_kwargs`` text, as a string of the same form for rl-zoo3 to evaluate (the
    entry's names, e.g. ``RBFFeaturesExtractor``, stay names): ``"dict(<entry>, **<trial>)"``.
    ``trial`` itself when there is no entry text or a value of ``trial`` is not a literal."""
    if not entry or not _is_literal(trial):
        return trial
    return f"dict({entry}, **{trial!r})"


def worker_name() -> str:
    """``host:pid`` of this process, stored on each trial as the ``worker`` user attribute."""
    return f"{socket.gethostname()}:{os.getpid()}"


def sample_d3ql_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """Sample D3QL hyperparameters (rl-zoo3 sampler signature).

    Search space (units: steps are env steps, i.e. slots for the UAV envs):

    - ``gamma = 1 - one_minus_gamma``, ``one_minus_gamma`` log-uniform in ``[1e-4, 0.1]``
      (``gamma`` in ``[0.9, 0.9999]``; the paper uses 0.9);
    - ``learning_rate`` log-uniform in ``[1e-5, 3e-3]``; ``batch_size = 2**k``, ``k`` in 4..9;
    - ``buffer_size`` in :data:`BUFFER_SIZES`, ``learning_starts`` in :data:`LEARNING_STARTS`;
    - ``exploration_fraction`` in ``[0.01, 0.5]``, ``exploration_final_eps`` in ``[0, 0.2]``;
    - ``target_update_interval`` log-uniform integer in ``[1, 20000]`` steps;
    - ``train_freq`` log-uniform integer in ``[1, 16]`` steps, ``gradient_steps`` in 1..4
      (not when ``trial.params`` already holds ``gradient_steps_per_slot``: on an entry with a
      ``GradientStepsPerSlot`` callback, which sets ``gradient_steps`` before every training
      phase, :meth:`sb3_d3ql.zoo.train.ExperimentManager.objective` samples that rate instead,
      :func:`sample_callback_params`);
    - ``n_steps`` (n-step return, over decisions for a ``semi_mdp`` entry) in 1..5;
    - ``net_arch`` in :data:`NET_ARCHS`, ``dueling_aggregation`` in ``("mean", "max")``,
      ``double_q`` in ``(True, False)``.

    Within :func:`entry_policy_kwargs` (every trial of ``sb3-d3ql train -optimize``), the
    sampled ``policy_kwargs`` are merged over the entry's, which the trial records.

    ``n_actions``, ``n_envs`` and ``additional_args`` are part of the zoo's signature and unused.
    The trial also gets the user attributes ``gamma``, ``batch_size`` and ``worker``.
    """
    sampled: dict[str, Any] = {
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-4, 0.1, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 1e-5, 3e-3, log=True),
        "batch_size_pow": trial.suggest_int("batch_size_pow", 4, 9),
        "buffer_size": trial.suggest_categorical("buffer_size", list(BUFFER_SIZES)),
        "learning_starts": trial.suggest_categorical("learning_starts", list(LEARNING_STARTS)),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.01, 0.5),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.2),
        "target_update_interval": trial.suggest_int("target_update_interval", 1, 20_000, log=True),
        "train_freq": trial.suggest_int("train_freq", 1, 16, log=True),
    }
    # Dead under a GradientStepsPerSlot, whose rate the manager's objective sampled instead.
    if "gradient_steps_per_slot" not in trial.params:
        sampled["gradient_steps"] = trial.suggest_int("gradient_steps", 1, 4)
    sampled |= {
        "n_steps": trial.suggest_int("n_steps", 1, 5),
        "net_arch": trial.suggest_categorical("net_arch", list(NET_ARCHS)),
        "dueling_aggregation": trial.suggest_categorical(
            "dueling_aggregation", list(DUELING_AGGREGATIONS)
        ),
        "double_q": trial.suggest_categorical("double_q", [True, False]),
    }
    trial.set_user_attr("gamma", 1.0 - sampled["one_minus_gamma"])
    trial.set_user_attr("batch_size", 2 ** sampled["batch_size_pow"])
    trial.set_user_attr("worker", worker_name())
    hyperparams = convert_d3ql_params(sampled)
    entry, text = getattr(_ENTRY, "value", None) or ({}, None)
    if entry:
        hyperparams["policy_kwargs"] = {**entry, **hyperparams["policy_kwargs"]}
        if text is not None:
            trial.set_user_attr(ENTRY_POLICY_KWARGS_ATTR, text)
    return hyperparams


def convert_d3ql_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Turn the params of a D3QL trial into ``D3QL`` keyword arguments.

    The zoo's off-policy converter maps ``one_minus_gamma``, ``batch_size_pow`` and the
    ``net_arch`` name; then ``gradient_steps`` is the sampled one, or none when none was sampled
    (the zoo's converter would tie it to ``train_freq``), and ``dueling_aggregation`` moves into
    ``policy_kwargs``. The :data:`CALLBACK_PARAMS` (``gradient_steps_per_slot``,
    ``reward_rate_horizon``) are kept as they are: entry overrides that
    :class:`sb3_d3ql.zoo.train.ExperimentManager` writes into the entry's callbacks.
    """
    params = dict(sampled_params)
    aggregation = params.pop("dueling_aggregation", None)
    gradient_steps = params.pop("gradient_steps", None)
    hyperparams = convert_offpolicy_params(params)
    hyperparams.pop("gradient_steps", None)
    if gradient_steps is not None:
        hyperparams["gradient_steps"] = gradient_steps
    if aggregation is not None:
        hyperparams["policy_kwargs"]["dueling_aggregation"] = aggregation
    return hyperparams


def sample_callback_params(trial: optuna.Trial, callbacks: list[Any]) -> dict[str, Any]:
    """Sample the :data:`CALLBACK_PARAMS` of the callbacks a zoo ``callback`` list holds.

    - ``gradient_steps_per_slot`` (``per_slot`` of a ``GradientStepsPerSlot``) log-uniform in
      :data:`GRADIENT_STEPS_PER_SLOT` (``[0.05, 2]`` gradient steps per training slot; the UAV
      entries' 0.27 is 4 per 15-slot decision);
    - ``reward_rate_horizon`` (``horizon`` of a ``GreedyRewardRate``) log-uniform integer in
      :data:`REWARD_RATE_HORIZON` (``[2000, 100000]`` slots; the UAV entries' is 20000).

    :param callbacks: the items of an entry's ``callback`` list (``"pkg.mod.Name"`` or
        ``{"pkg.mod.Name": kwargs}``; instances are not looked at).
    :return: the sampled values by parameter name (``{}`` for a list with neither callback).
    """
    names = {zoo.callback_name(item) for item in callbacks}
    sampled: dict[str, Any] = {}
    if CALLBACK_PARAMS["gradient_steps_per_slot"][0] in names:
        low, high = GRADIENT_STEPS_PER_SLOT
        sampled["gradient_steps_per_slot"] = trial.suggest_float(
            "gradient_steps_per_slot", low, high, log=True
        )
    if CALLBACK_PARAMS["reward_rate_horizon"][0] in names:
        low, high = REWARD_RATE_HORIZON
        sampled["reward_rate_horizon"] = trial.suggest_int(
            "reward_rate_horizon", low, high, log=True
        )
    return sampled


def set_callback_params(callbacks: list[Any], params: dict[str, Any]) -> list[Any]:
    """A new zoo ``callback`` list with the :data:`CALLBACK_PARAMS` in ``params`` set as keyword
    arguments of their callbacks.

    ``{"pkg.GradientStepsPerSlot": {"per_slot": 0.27}}`` with ``gradient_steps_per_slot: 0.5``
    becomes ``{"pkg.GradientStepsPerSlot": {"per_slot": 0.5}}`` (the item's other arguments
    kept; a bare ``"pkg.GradientStepsPerSlot"`` gets the argument); every other item is the
    same object as in ``callbacks``, which is left unchanged.

    :raises ValueError: a name not in :data:`CALLBACK_PARAMS`, a value that is not a number
        > 0, or a parameter whose callback the list does not hold.
    """
    unknown = sorted(set(params) - set(CALLBACK_PARAMS))
    if unknown:
        raise ValueError(f"{unknown[0]!r} is not one of {sorted(CALLBACK_PARAMS)}")
    out = list(callbacks)
    for name, value in params.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"{name} must be a number > 0, got {value!r}")
        callback, keyword = CALLBACK_PARAMS[name]
        found = [i for i, item in enumerate(out) if zoo.callback_name(item) == callback]
        if not found:
            held = [n for n in map(zoo.callback_name, out) if n is not None]
            raise ValueError(
                f"{name} sets {keyword} of a {callback} callback, and the entry's callback "
                f"list has none (it holds {held})"
            )
        for i in found:
            item = out[i]
            path, kwargs = next(iter(item.items())) if isinstance(item, dict) else (item, None)
            out[i] = {path: {**(kwargs or {}), keyword: value}}
    return out


def callback_params(callbacks: list[Any]) -> dict[str, Any]:
    """The :data:`CALLBACK_PARAMS` a zoo ``callback`` list sets, by parameter name: the keyword
    of each such callback item that gives it (``{"pkg.GradientStepsPerSlot": {"per_slot":
    0.27}}`` -> ``{"gradient_steps_per_slot": 0.27}``); the inverse of
    :func:`set_callback_params`."""
    found: dict[str, Any] = {}
    for name, (callback, keyword) in CALLBACK_PARAMS.items():
        for item in callbacks:
            if isinstance(item, dict) and zoo.callback_name(item) == callback:
                kwargs = next(iter(item.values())) or {}
                if keyword in kwargs:
                    found[name] = kwargs[keyword]
    return found


def sample_qlearning_params(
    trial: optuna.Trial, n_actions: int, n_envs: int, additional_args: dict[str, Any]
) -> dict[str, Any]:
    """Sample tabular Q-learning hyperparameters (rl-zoo3 sampler signature).

    ``gamma = 1 - one_minus_gamma`` with ``one_minus_gamma`` log-uniform in ``[1e-4, 0.1]``;
    ``learning_rate`` (the paper's beta) log-uniform in ``[0.01, 1]``; ``exploration_fraction``
    in ``[0.05, 1]``; ``exploration_final_eps`` in ``[0, 0.1]``. Sets the ``gamma`` and
    ``worker`` user attributes.
    """
    sampled = {
        "one_minus_gamma": trial.suggest_float("one_minus_gamma", 1e-4, 0.1, log=True),
        "learning_rate": trial.suggest_float("learning_rate", 0.01, 1.0, log=True),
        "exploration_fraction": trial.suggest_float("exploration_fraction", 0.05, 1.0),
        "exploration_final_eps": trial.suggest_float("exploration_final_eps", 0.0, 0.1),
    }
    trial.set_user_attr("gamma", 1.0 - sampled["one_minus_gamma"])
    trial.set_user_attr("worker", worker_name())
    return convert_qlearning_params(sampled)


def convert_qlearning_params(sampled_params: dict[str, Any]) -> dict[str, Any]:
    """Turn the params of a Q-learning trial into ``QLearning`` keyword arguments."""
    hyperparams = dict(sampled_params)
    hyperparams["gamma"] = 1.0 - hyperparams.pop("one_minus_gamma")
    return hyperparams


def default_study_name(
    algo: str, env_id: str, env_kwargs: Sequence[str] = (), n_timesteps: int = -1
) -> str:
    """The study name used when ``--study-name`` is not given: ``<algo>_<env_id>``, then the
    ``--env-kwargs`` items (``"t_b:30"``, by key, the last of a repeated key, joined by ``,``)
    and ``n<N>`` for ``-n N`` (``N > 0``), each after a ``_``: trials of another setting or
    budget go to a study of their own instead of being compared with these
    (``d3ql_UAVDataCollection-v0_t_b:30_n50000``).
    """
    parts = [algo, env_id]
    if env_kwargs:
        given = dict(item.partition(":")[::2] for item in env_kwargs)  # the last one wins
        parts.append(",".join(f"{key}:{value}" for key, value in sorted(given.items())))
    if n_timesteps > 0:
        parts.append(f"n{n_timesteps}")
    return "_".join(parts)


def default_storage(log_folder: str | os.PathLike[str], algo: str) -> str:
    """The storage used when ``--storage`` is not given: ``sqlite:///<log_folder>/<algo>/optuna.db``.

    The folder is created. One file per algorithm holds every study of that algorithm (one per
    env, see :func:`default_study_name`).
    """
    folder = Path(log_folder).resolve() / algo
    folder.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{folder / 'optuna.db'}"


def is_rdb_url(storage: object) -> bool:
    """Whether rl-zoo3 passes ``storage`` to Optuna as an SQLAlchemy URL (SQLite, PostgreSQL...).

    rl-zoo3 opens a ``*.log`` path as a journal file itself; ``redis`` URLs are not RDB.
    """
    return (
        isinstance(storage, str)
        and "://" in storage
        and not storage.endswith(".log")
        and not storage.startswith("redis")
    )


def _check_positive(name: str, value: int | None, allow_none: bool = True) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise ValueError(f"{name} must be a positive integer (seconds or count), got {value!r}")


class StorageError(RuntimeError):
    """A storage URL that cannot be opened: a missing driver, an unreachable server."""


#: Python modules of the SQLAlchemy drivers, by URL dialect (``postgresql+psycopg2`` etc.).
_DRIVERS = {
    "postgresql": "psycopg",
    "postgresql+psycopg": "psycopg",
    "postgresql+psycopg2": "psycopg2",
    "mysql": "MySQLdb",
    "mysql+pymysql": "pymysql",
}


def _installed(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None


def normalize_url(url: str) -> str:
    """``url`` with the PostgreSQL driver that is installed.

    SQLAlchemy 2 reads a bare ``postgresql://`` as psycopg 3; the ``[postgres]`` extra of this
    package installs psycopg2. A bare ``postgresql://`` (or ``postgres://``) URL becomes
    ``postgresql+psycopg2://`` when psycopg 3 is missing and psycopg2 is installed; every other
    URL is returned unchanged.
    """
    scheme, sep, rest = url.partition("://")
    if sep and scheme in ("postgresql", "postgres"):
        if not _installed("psycopg") and _installed("psycopg2"):
            return f"postgresql+psycopg2://{rest}"
        if scheme == "postgres":
            return f"postgresql://{rest}"
    return url


#: File suffixes of SQLite databases: given as a plain path, they are refused (a path is read
#: as a journal file), with the ``sqlite:///`` URL to give instead.
SQLITE_SUFFIXES = (".db", ".sqlite", ".sqlite3")


def check_storage_url(url: str, journal_suffix: str | None = None) -> None:
    """Refuse (``ValueError`` naming ``--storage``) a storage that cannot be opened: an RDB URL
    whose SQLAlchemy dialect is unknown (``sqllite://``) or whose driver is not installed (with
    the package to install), a SQLite file in a missing folder, and a path (a journal file)
    that names a SQLite database or, with ``journal_suffix``, does not end in it (rl-zoo3 reads
    only ``*.log`` paths as journal files), or a file that is not an Optuna journal."""
    if "://" not in url:
        if Path(url).suffix in SQLITE_SUFFIXES:
            raise ValueError(
                f"--storage {url}: a path is read as a journal file; for a SQLite database "
                f"give the URL sqlite:///{url}"
            )
        if journal_suffix is not None and not url.endswith(journal_suffix):
            raise ValueError(
                f"--storage {url}: neither a database URL (sqlite:///FILE, postgresql://...) "
                f"nor a journal file ending in {journal_suffix}"
            )
        if Path(url).is_file():
            check_journal_file(Path(url))
        return
    if not is_rdb_url(url):
        return
    scheme = normalize_url(url).partition("://")[0]
    try:
        import sqlalchemy.engine

        sqlalchemy.engine.make_url(normalize_url(url)).get_dialect()
    except Exception as error:  # NoSuchModuleError, ArgumentError: no such database URL
        raise ValueError(
            f"--storage {describe(url)}: not a database URL SQLAlchemy can open "
            f"({type(error).__name__}: {str(error).splitlines()[0]})"
        ) from None
    database = sqlite_file(url)
    if database is not None and not database.parent.is_dir():
        raise ValueError(f"--storage {url}: the folder {database.parent} does not exist")
    module = _DRIVERS.get(scheme)
    if module is not None and not _installed(module):
        package = {"psycopg": "psycopg[binary]", "psycopg2": "psycopg2-binary"}.get(module, module)
        raise ValueError(
            f"--storage {scheme}:// needs the Python module {module!r}: pip install {package} "
            "(or pip install 'sb3-d3ql[postgres]' and a postgresql+psycopg2:// URL)"
        )


def sqlite_file(url: str) -> Path | None:
    """The database file of a ``sqlite:///`` URL (``None`` for any other storage and for
    ``sqlite:///:memory:``)."""
    if not is_rdb_url(url):
        return None
    scheme, _, rest = normalize_url(url).partition("://")
    if scheme != "sqlite" or not rest.startswith("/") or rest == "/:memory:":
        return None
    return Path(rest[1:])


def check_journal_file(path: Path) -> None:
    """Refuse (``ValueError`` naming ``--storage``) a file that is not an Optuna journal: each
    of its complete lines must be a JSON record with an ``op_code`` (Optuna would append its
    records to any other file, and read it back with a bare ``JSONDecodeError``)."""
    with path.open("rb") as file:
        for number, line in enumerate(file, start=1):
            if not line.endswith(b"\n"):
                break  # the last record, which another process may be writing
            try:
                record = json.loads(line)
            except ValueError:
                record = None
            if not (isinstance(record, dict) and "op_code" in record):
                raise ValueError(
                    f"--storage {path}: not an Optuna journal (line {number} is not a journal "
                    "record); give a new file, or the journal of the study"
                )


def journal_storage(path: str | Path) -> optuna.storages.JournalStorage:
    """The Optuna storage of a journal file (a ``--storage`` path such as ``study.log``, as
    rl-zoo3 reads one)."""
    from optuna.storages.journal import JournalFileBackend

    return optuna.storages.JournalStorage(JournalFileBackend(str(path)))


def describe(url: str) -> str:
    """``url`` without its password (a storage that is no URL, e.g. a journal file path, as it
    is)."""
    import sqlalchemy.engine

    if not is_rdb_url(url):
        return url

    try:
        return sqlalchemy.engine.make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url.split("://")[0] + "://..."


def make_storage(
    url: str,
    heartbeat_interval: int = DEFAULT_HEARTBEAT_INTERVAL,
    grace_period: int | None = None,
    max_retry: int | None = DEFAULT_MAX_RETRY,
) -> RDBStorage:
    """An Optuna ``RDBStorage`` with heartbeats and retries of stale trials.

    :param url: SQLAlchemy URL (``sqlite:///path.db``, ``postgresql://user:pw@host/db``, ...).
    :param heartbeat_interval: seconds between heartbeats of a running trial (> 0).
    :param grace_period: seconds without heartbeat after which a running trial is stale
        (> 0; ``None``: Optuna's default, twice the interval).
    :param max_retry: times a stale trial is re-run (a new ``WAITING`` trial with the same
        params, ``system_attrs["failed_trial"]`` naming the original); ``None``: no limit.

    Opening retries (:data:`SCHEMA_ATTEMPTS` times) when another worker is creating Optuna's
    tables in the same empty database at the same moment (PostgreSQL refuses the duplicate
    ``CREATE TYPE``), so N workers can start together on a fresh database.
    """
    _check_positive("heartbeat_interval", heartbeat_interval, allow_none=False)
    _check_positive("grace_period", grace_period)
    if max_retry is not None and (
        isinstance(max_retry, bool) or not isinstance(max_retry, int) or max_retry < 0
    ):
        raise ValueError(f"max_retry must be None or an integer >= 0, got {max_retry!r}")
    check_storage_url(url)
    url = normalize_url(url)
    engine_kwargs: dict[str, Any] = {"pool_pre_ping": True}
    if url.startswith("sqlite"):
        engine_kwargs = {"connect_args": {"timeout": SQLITE_LOCK_TIMEOUT}}
    for attempt in range(SCHEMA_ATTEMPTS):
        try:
            with warnings.catch_warnings():
                # Heartbeats and the retry callback are marked experimental by Optuna
                warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
                return RDBStorage(
                    url,
                    engine_kwargs=engine_kwargs,
                    heartbeat_interval=heartbeat_interval,
                    grace_period=grace_period,
                    heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(
                        max_retry=max_retry
                    ),
                )
        except (sqlalchemy.exc.IntegrityError, sqlalchemy.exc.ProgrammingError):
            # N workers started at once on an empty database all create Optuna's tables;
            # PostgreSQL refuses all but one (duplicate type/table). The tables now exist.
            if attempt == SCHEMA_ATTEMPTS - 1:
                raise
            time.sleep(0.5 * (attempt + 1))
        except sqlalchemy.exc.OperationalError as error:
            # SQLite's "database is locked" while another worker creates the tables, or a
            # server that cannot be reached: retried, then one line naming the storage.
            if attempt == SCHEMA_ATTEMPTS - 1:
                reason = str(error.orig).strip().splitlines()[0] if error.orig else str(error)
                raise StorageError(f"cannot open the storage {describe(url)}: {reason}") from None
            time.sleep(0.5 * (attempt + 1))
    raise AssertionError("unreachable")


@contextlib.contextmanager
def heartbeat_storages(
    heartbeat_interval: int = DEFAULT_HEARTBEAT_INTERVAL,
    grace_period: int | None = None,
    max_retry: int | None = DEFAULT_MAX_RETRY,
) -> Iterator[None]:
    """Within the block, ``optuna.create_study(storage=<RDB URL>)`` gets :func:`make_storage`.

    rl-zoo3's ``ExperimentManager.hyperparameters_optimization`` passes ``--storage`` to
    ``optuna.create_study`` as a string, which Optuna opens without heartbeat. This is the one
    place where a storage object can be put in its stead without copying the zoo's code; other
    storages (``*.log`` journals, in-memory, objects) pass through unchanged.
    """
    # Validate now, not at the first create_study call
    make_kwargs = {
        "heartbeat_interval": heartbeat_interval,
        "grace_period": grace_period,
        "max_retry": max_retry,
    }
    _check_positive("heartbeat_interval", heartbeat_interval, allow_none=False)
    _check_positive("grace_period", grace_period)
    original = optuna.create_study

    def create_study(*args: Any, storage: Any = None, **kwargs: Any) -> optuna.Study:
        if is_rdb_url(storage):
            storage = make_storage(storage, **make_kwargs)
        return original(*args, storage=storage, **kwargs)

    optuna.create_study = create_study  # type: ignore[assignment]
    try:
        yield
    finally:
        optuna.create_study = original  # type: ignore[assignment]
