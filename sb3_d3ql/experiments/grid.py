"""The run grid of an experiment as an Optuna study: Optuna hands out the runs, any number of
worker processes on any number of machines share one grid through one storage.

Design (no scheduler of our own):

- The grid is a list of :class:`~sb3_d3ql.experiments.runners.RunSpec`; the study samples the
  run index with :class:`optuna.samplers.GridSampler` over ``{"run": [0, ..., n - 1]}``. The
  study name carries a hash of the run keys, so workers only share a study if they share
  the grid.
- A run's record (metrics, curve, trace) is the ``"record"`` user attribute of its COMPLETE
  trial; a worker also writes it to ``OUT/runs/<hash>.json`` atomically (temporary file, then
  a hard link that fails if the file exists: first result wins, nothing half-written is
  ever under the final name).
- GridSampler semantics (optuna/samplers/_grid.py): trial ``i < n`` gets grid point ``i``;
  later trials get an unvisited point, and once every point has started, a point that has not
  *finished*, i.e. one still running in another worker. A finished point is "visited" even if
  its trial FAILED. So, before running, the objective

  1. prunes the trial if the run already has a result (storage or ``OUT/runs``);
  2. with heartbeats (RDB storages: SQLite, PostgreSQL, ...), stops this worker if another
     live trial is running the same point (the sampler only offers running points once
     nothing else is left), so a grid's tail is not computed twice;

  and the driver re-enqueues, at start-up, runs whose trials all FAILED (or were lost). Stale
  trials of crashed workers are failed by Optuna's heartbeat and retried by
  :class:`optuna.storages.RetryHeartbeatStaleTrialCallback`; a re-queued trial that two local
  workers pop at once (SQLite has no row locks) is run by the first to claim it
  (:func:`claim_trial`), and the other goes on. Two workers can still, rarely,
  compute the same run at the same moment (or without heartbeats, e.g. a journal file); the
  results are deduplicated (the first record of a run key wins), so every grid point appears
  exactly once in the results.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing
import os
import sys
import tempfile
import time
import uuid
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import optuna
from optuna.storages._heartbeat import is_heartbeat_enabled
from optuna.trial import TrialState

from sb3_d3ql import zoo

# FILE_MODE (the mode of the files written) is re-exported: it was defined here.
from sb3_d3ql.common.files import FILE_MODE as FILE_MODE
from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.experiments.runners import ZOO_ENV_ID, RunContext, RunSpec, execute
from sb3_d3ql.zoo.tuning import DEFAULT_MAX_RETRY, journal_storage, make_storage

#: Heartbeat of RDB storages (seconds) and the silence after which a trial is stale.
HEARTBEAT_INTERVAL = 5
GRACE_PERIOD = 30
#: Retries of a trial whose worker vanished (heartbeat stale).
MAX_RETRY = DEFAULT_MAX_RETRY


def default_storage(out: Path) -> str:
    """The embedded storage of an output directory: ``sqlite:///OUT/grid.db``."""
    return f"sqlite:///{Path(out).resolve() / 'grid.db'}"


def open_storage(storage: str) -> optuna.storages.BaseStorage:
    """An Optuna storage from a URL (RDB, with heartbeats) or a journal file path.

    :param storage: ``sqlite:///path.db``, ``postgresql://...`` (any SQLAlchemy URL), or a path
        to a ``JournalFileBackend`` file (no heartbeat: crashed runs are recomputed, and
        simultaneous duplicates are deduplicated).
    """
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    if "://" in storage:
        return make_storage(
            storage, heartbeat_interval=HEARTBEAT_INTERVAL, grace_period=GRACE_PERIOD,
            max_retry=MAX_RETRY,
        )  # fmt: skip
    Path(storage).parent.mkdir(parents=True, exist_ok=True)
    return journal_storage(storage)


def study_name(experiment: str, specs: Sequence[RunSpec]) -> str:
    """``reproduce-<experiment>-<hash of the run keys>``: one study per grid."""
    digest = hashlib.sha1("\n".join(s.key for s in specs).encode()).hexdigest()[:12]
    return f"reproduce-{experiment}-{digest}"


def _record_path(out: Path, key: str) -> Path:
    return Path(out) / "runs" / (hashlib.sha1(key.encode()).hexdigest()[:20] + ".json")


def write_record(out: Path, record: dict[str, Any]) -> bool:
    """Write ``record`` to ``OUT/runs`` atomically, unless that run already has a file.

    :return: whether this call wrote it (``False``: an earlier result is kept).
    """
    path = _record_path(out, record["key"])
    return atomic_write_text(path, json.dumps(record), overwrite=False)


def read_local_record(out: Path, key: str) -> dict[str, Any] | None:
    """The record of run ``key`` in ``OUT/runs``, or ``None``."""
    path = _record_path(out, key)
    if not path.exists():
        return None
    with path.open() as f:
        record = json.load(f)
    return record if record.get("key") == key else None


def _split_entry(key: str) -> tuple[str, list[str]]:
    """``key`` without its ``zoo<digest>`` fields (the learners' zoo entries), and the digests
    of those fields."""
    parts = key.split("|")
    digests = [part[3:] for part in parts if part.startswith("zoo")]
    return "|".join(part for part in parts if not part.startswith("zoo")), digests


def _without_entry(key: str) -> str:
    """``key`` without its ``zoo<digest>`` field (the learner's zoo entry)."""
    return _split_entry(key)[0]


def other_entry_records(out: Path, keys: Sequence[str]) -> dict[str, str]:
    """The runs of ``keys`` that ``OUT/runs`` holds only under another zoo entry: each such
    key, mapped to the key of the record found (the same run with another ``zoo<digest>``)."""
    wanted = {_without_entry(key): key for key in keys}
    found: dict[str, str] = {}
    for stored in _stored_keys(out):
        key = wanted.get(_without_entry(stored))
        if key is not None and stored != key:
            found.setdefault(key, stored)
    return found


def other_runs_recorded(out: Path, experiment: str, keys: Sequence[str]) -> list[str]:
    """The keys of the records in ``OUT/runs`` of ``experiment`` that are none of ``keys``:
    runs made with other flags (another ``--preset``, ``--seeds``, budget or algorithm)."""
    wanted = set(keys)
    return [k for k in _stored_keys(out) if k.split("|", 1)[0] == experiment and k not in wanted]


def _stored_keys(out: Path) -> list[str]:
    """The run key of every readable record in ``OUT/runs``, in file-name order."""
    keys = []
    for path in sorted((Path(out) / "runs").glob("*.json")):
        with contextlib.suppress(OSError, ValueError, AttributeError):
            keys.append(str(json.loads(path.read_text()).get("key")))
    return keys


class KeptEntriesError(ValueError):
    """A grid would train, into an ``OUT`` that keeps the zoo entries of its runs, runs with
    entries it does not keep (:func:`check_kept_entries`)."""


def check_kept_entries(out: Path, keys: Sequence[str]) -> None:
    """Refuse to run ``keys`` into ``out`` when ``OUT/zoo_configs`` keeps the zoo entries of the
    runs in ``OUT`` (as the committed result sets do) and some of ``keys`` train with an entry
    it does not keep (their ``zoo<digest>``, against the digests of the kept entries of
    :data:`~sb3_d3ql.experiments.runners.ZOO_ENV_ID`): ``KeptEntriesError`` saying how to use
    the kept entries. Keys without a zoo entry (fixed speeds, the exact optimum) pass."""
    kept = Path(out) / "zoo_configs"
    if not kept.is_dir():
        return
    digests = zoo.folder_digests(kept, ZOO_ENV_ID)
    foreign = [key for key in keys if any(d not in digests for d in _split_entry(key)[1])]
    if foreign:
        raise KeptEntriesError(
            f"{len(foreign)} of these runs would train with zoo entries (from {zoo.config_dir()}) "
            f"that {kept} does not keep, and it keeps the entries of the runs in {Path(out)}: "
            f"to run them with the kept entries, set {zoo.CONFIG_DIR_ENV}={kept}; to train "
            "with the entries in use, pass another --out"
        )


def withheld_outputs(
    out: Path,
    pending: Sequence[str],
    report_only: bool,
    experiment: str | None = None,
    n_runs: int | None = None,
) -> dict[str, str]:
    """The pending runs that make a ``report_only`` call leave the outputs in ``out`` as they
    are, each mapped to why: the key of its record under another zoo entry
    (:func:`other_entry_records`), or ``""`` when none of the ``n_runs`` runs asked for is
    recorded while ``OUT/runs`` holds runs of ``experiment`` made with other flags
    (:func:`other_runs_recorded`; the outputs were written from those). Empty (write the
    outputs) when not ``report_only`` or neither is the case."""
    if not (report_only and pending):
        return {}
    withheld = other_entry_records(out, pending)
    unrecorded = not withheld and experiment is not None and len(pending) == n_runs
    if unrecorded and other_runs_recorded(out, experiment, pending):
        withheld = {key: "" for key in pending}
    return withheld


def print_pending(label: str, out: Path, result: dict[str, Any]) -> None:
    """Say on stderr how many runs of ``result`` are pending and, of those, how many ``OUT/runs``
    holds under another zoo entry (``result["withheld"]``: the outputs were not written)."""
    print(
        f"[{label}] {len(result['pending'])} run(s) pending: the same command resumes them (a "
        "failed run runs again; one whose process died, once it has had no heartbeat for "
        f"{GRACE_PERIOD} s; one another process runs is left to it)",
        file=sys.stderr,
    )
    withheld = result.get("withheld") or {}
    if withheld and not any(withheld.values()):
        print(
            f"[{label}] none of them is recorded, but {Path(out) / 'runs'} holds runs of "
            f"{label} made with other flags (another --preset, --seeds, budget or "
            "--algorithms): the outputs were not written (they were made from those runs); "
            "pass the flags those runs were made with",
            file=sys.stderr,
        )
        return
    other = withheld or other_entry_records(out, result["pending"])
    if other:
        effect = (
            "the outputs were not written (the files in OUT were made from those records)"
            if result.get("withheld")
            else "so the outputs leave them out"
        )
        print(
            f"[{label}] {len(other)} of them have records in {Path(out) / 'runs'} made with "
            f"another zoo entry (the zoo<digest> of their keys differs): {effect}; to report "
            "those runs, point SB3_D3QL_ZOO_CONFIGS at the entries they ran with (the committed "
            "result sets keep theirs in OUT/zoo_configs)",
            file=sys.stderr,
        )


def _storage_records(study: optuna.Study) -> dict[str, dict[str, Any]]:
    """First (lowest trial number) COMPLETE record of each run key in the study."""
    records: dict[str, dict[str, Any]] = {}
    for t in sorted(
        study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)), key=lambda t: t.number
    ):
        record = t.user_attrs.get("record")
        if record is not None:
            records.setdefault(record["key"], record)
    return records


#: The study's user attribute naming this instance of it (a study made again under the same
#: name, e.g. after its database file was deleted, gets a new one): the key of trial claims.
GRID_ID_ATTR = "grid_id"


def _load_or_create(name: str, storage: str, n: int) -> optuna.Study:
    sampler = optuna.samplers.GridSampler({"run": list(range(n))}, seed=0)
    study = optuna.create_study(
        study_name=name,
        storage=open_storage(storage),
        sampler=sampler,
        direction="maximize",
        load_if_exists=True,
    )
    if GRID_ID_ATTR not in study.user_attrs:
        study.set_user_attr(GRID_ID_ATTR, uuid.uuid4().hex)
    return study


class _TakenElsewhere(BaseException):
    """The trial is another local process's (see :func:`claim_trial`): leave it untold.

    A ``BaseException`` so that Optuna's ``optimize`` passes it on without telling the trial
    (it tells ``Exception`` and ``KeyboardInterrupt`` as FAIL); the worker loop catches it.
    """


def claim_trial(grid_id: str, trial_id: int) -> bool:
    """Take trial ``trial_id`` of the study ``grid_id`` (:data:`GRID_ID_ATTR`) for this
    process, once per machine.

    Two local workers can pop the same re-queued (``WAITING``) trial of a SQLite storage at
    the same moment (SQLite has no row locks); both would run it, and the second to finish
    could not tell it (Optuna: "Cannot tell a COMPLETE trial") and would stop. The claim is
    an empty file made with ``O_EXCL`` in the temporary directory.

    :return: ``True`` for the first caller, ``False`` for any later one.
    """
    folder = Path(tempfile.gettempdir()) / "sb3-d3ql-trials" / grid_id
    folder.mkdir(parents=True, exist_ok=True)
    try:
        os.close(os.open(folder / str(trial_id), os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


def _optimize(study: optuna.Study, objective: Any, **kwargs: Any) -> None:
    """``study.optimize`` until the grid is exhausted, past trials another process took."""
    while True:
        try:
            study.optimize(objective, n_trials=None, **kwargs)
            return
        except _TakenElsewhere:
            continue


class _Objective:
    def __init__(
        self, specs: Sequence[RunSpec], out: Path, heartbeat: bool, progress: bool = False
    ) -> None:
        self.specs, self.out, self.heartbeat = list(specs), Path(out), heartbeat
        self.context = RunContext(models=self.out / "models", progress=progress)

    def __call__(self, trial: optuna.Trial) -> float:
        grid_id = trial.study.user_attrs.get(GRID_ID_ATTR)
        if grid_id is not None and not claim_trial(grid_id, trial._trial_id):
            raise _TakenElsewhere
        index = trial.suggest_int("run", 0, len(self.specs) - 1)
        spec = self.specs[index]
        trial.set_user_attr("run_key", spec.key)
        study = trial.study
        local = read_local_record(self.out, spec.key)
        if local is not None or spec.key in _storage_records(study):
            raise optuna.TrialPruned(f"{spec.key} already has a result")
        if self.heartbeat and self._running_elsewhere(study, index, trial.number):
            study.stop()  # only running points are left: nothing for this worker to do
            raise optuna.TrialPruned(f"{spec.key} is running in another worker")
        record = execute(spec, self.context)
        trial.set_user_attr("record", record)
        write_record(self.out, record)
        return float(record["average_reward"])

    @staticmethod
    def _running_elsewhere(study: optuna.Study, index: int, number: int) -> bool:
        running = study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))
        return any(t.number != number and t.params.get("run") == index for t in running)


def _enqueue_lost(study: optuna.Study, specs: Sequence[RunSpec], done: set[str]) -> int:
    """Enqueue the runs without a result whose trials all finished (FAILED, or pruned while
    another worker ran them and then failed); GridSampler counts those points as visited."""
    active = {TrialState.RUNNING, TrialState.WAITING}
    tried: set[int] = set()
    busy: set[int] = set()
    for t in study.get_trials(deepcopy=False):
        index = t.params.get("run")
        if index is None:
            continue
        (busy if t.state in active else tried).add(index)
    lost = [i for i, s in enumerate(specs) if s.key not in done and i in tried and i not in busy]
    for i in lost:
        study.enqueue_trial({"run": i})
    return len(lost)


def collect(
    specs: Sequence[RunSpec], out: Path, storage: str | None = None, experiment: str = "grid"
) -> dict[str, dict[str, Any]]:
    """The records of ``specs`` found in ``OUT/runs`` and in the study: one per run key."""
    records = {}
    for spec in specs:
        record = read_local_record(out, spec.key)
        if record is not None:
            records[spec.key] = record
    if storage is not None and len(records) < len(specs):
        name = study_name(experiment, specs)
        with contextlib.suppress(KeyError):
            study = optuna.load_study(study_name=name, storage=open_storage(storage))
            wanted = {s.key for s in specs}
            for key, record in _storage_records(study).items():
                if key in wanted:
                    records.setdefault(key, record)
    return records


def _worker(
    name: str,
    storage: str,
    specs: Sequence[RunSpec],
    out: Path,
    threads: int = 1,
    progress: bool = False,
) -> None:
    """One worker: take runs from the study until the grid is exhausted (``progress``: each
    training shows its slot progress bar)."""
    import torch

    torch.set_num_threads(threads)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = _load_or_create(name, storage, len(specs))
    heartbeat = is_heartbeat_enabled(study._storage)
    objective = _Objective(specs, out, heartbeat, progress)
    try:
        _optimize(study, objective, gc_after_trial=True)
    except KeyboardInterrupt:
        # Ctrl-C reaches every worker: Optuna has failed the run in progress (a rerun takes
        # it again); the command that started the worker processes says so, once.
        if multiprocessing.parent_process() is None:
            raise  # this worker is the command's own process


def run_grid(
    specs: Sequence[RunSpec],
    out: Path,
    experiment: str = "grid",
    storage: str | None = None,
    n_jobs: int = 1,
    progress: bool = True,
) -> dict[str, dict[str, Any]]:
    """Run every spec that has no result yet, with ``n_jobs`` local worker processes.

    Other machines join with the same arguments and ``storage``. Returns the records found
    at the end (one per run key; a run still running elsewhere may be missing).

    :param specs: the grid (keys must be unique).
    :param out: output directory (``OUT/runs/*.json``; the default storage ``OUT/grid.db``).
    :param experiment: name of the experiment (part of the study name).
    :param storage: Optuna storage URL or journal path; default :func:`default_storage`.
    :param n_jobs: local worker processes (>= 1); 1 runs in this process.
    :raises KeptEntriesError: before any run, if ``OUT/zoo_configs`` keeps entries and a
        pending run trains with another (:func:`check_kept_entries`).
    """
    if not isinstance(n_jobs, int) or n_jobs < 1:
        raise ValueError(f"n_jobs must be an integer >= 1, got {n_jobs!r}")
    specs = list(specs)
    keys = [s.key for s in specs]
    if len(set(keys)) != len(keys):
        raise ValueError("specs: run keys must be unique")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    storage = storage or default_storage(out)
    done = collect(specs, out, storage, experiment)
    if len(done) == len(specs) or not specs:
        return done
    check_kept_entries(out, [key for key in keys if key not in done])
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    name = study_name(experiment, specs)
    study = _load_or_create(name, storage, len(specs))
    _enqueue_lost(study, specs, set(done))
    bar = _progress_bar(len(specs), len(done), experiment, progress)
    try:
        if n_jobs == 1:
            _run_here(name, storage, specs, out, bar, progress)
            # A point given up while another process ran it may still have no result (that
            # process stopped too): re-enqueue such points and run them here.
            for _ in range(MAX_RETRY):
                done = collect(specs, out, storage, experiment)
                if len(done) == len(specs) or not _enqueue_lost(study, specs, set(done)):
                    break
                _run_here(name, storage, specs, out, bar, progress)
        else:
            context = multiprocessing.get_context("spawn")
            workers = [
                context.Process(
                    target=_worker, args=(name, storage, specs, out, 1, progress), daemon=False
                )
                for _ in range(n_jobs)
            ]
            for w in workers:
                w.start()
            while any(w.is_alive() for w in workers):
                time.sleep(1.0)
                if bar is not None:
                    _update(bar, sum(_record_path(out, s.key).exists() for s in specs))
            failed = [w.exitcode for w in workers if w.exitcode]
            if failed:
                raise RuntimeError(f"{len(failed)} worker(s) failed (exit codes {failed})")
    finally:
        records = collect(specs, out, storage, experiment)
        _update(bar, len(records))
        if bar is not None:
            bar.close()
    return records


def _run_here(
    name: str, storage: str, specs: Sequence[RunSpec], out: Path, bar: Any, progress: bool
) -> None:
    study = _load_or_create(name, storage, len(specs))
    heartbeat = is_heartbeat_enabled(study._storage)

    def tick(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        if bar is not None and trial.state == TrialState.COMPLETE:
            bar.update(1)

    objective = _Objective(specs, out, heartbeat, progress)
    _optimize(study, objective, callbacks=[tick])


def _progress_bar(total: int, initial: int, experiment: str, enabled: bool) -> Any:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=f"reproduce {experiment}", unit="run")


def _update(bar: Any, n: int) -> None:
    if bar is not None and n > bar.n:
        bar.update(n - bar.n)
