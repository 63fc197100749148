"""The run grid as an Optuna study: exactly-once results, resume, atomic records."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import optuna
import pytest

from sb3_d3ql.experiments import grid
from sb3_d3ql.experiments.grid import (
    collect,
    default_storage,
    read_local_record,
    run_grid,
    study_name,
    write_record,
)
from sb3_d3ql.experiments.runners import RunSpec

REPO = Path(__file__).resolve().parents[1]


def cheap_grid(n_values: int = 4, eval_slots: int = 400) -> list[RunSpec]:
    """Fixed-speed runs (no training): 3 speeds x ``n_values`` battery replacement times."""
    return [
        RunSpec("t_b", name, 0, sweep="t_b", value=float(5 + 5 * i), eval_slots=eval_slots)
        for i in range(n_values)
        for name in ("lowest", "middle", "highest")
    ]


WORKER = textwrap.dedent(
    """
    import sys
    from pathlib import Path
    from sb3_d3ql.experiments.grid import run_grid
    sys.path.insert(0, {tests!r})
    from test_grid import cheap_grid
    run_grid(cheap_grid(4, 2000), Path({out!r}), "t_b", {storage!r}, progress=False)
    """
)


@pytest.mark.parametrize("backend", ["sqlite", "journal"])
@pytest.mark.slow
def test_two_worker_processes_share_one_grid_exactly_once(tmp_path, backend):
    storage = default_storage(tmp_path) if backend == "sqlite" else str(tmp_path / "grid.journal")
    code = WORKER.format(tests=str(REPO / "tests"), out=str(tmp_path), storage=storage)
    procs = [
        subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stderr=subprocess.PIPE)
        for _ in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err.decode()[-3000:]
    specs = cheap_grid(4, 2000)
    records = collect(specs, tmp_path, storage, "t_b")
    # Every grid point has exactly one result, and it is the result of that point.
    assert sorted(records) == sorted(s.key for s in specs)
    for spec in specs:
        assert records[spec.key]["algorithm"] == spec.algorithm
        assert records[spec.key]["value"] == spec.value
    files = list((tmp_path / "runs").glob("*.json"))
    assert len(files) == len(specs)
    study = optuna.load_study(
        study_name=study_name("t_b", specs), storage=grid.open_storage(storage)
    )
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert {t.user_attrs["run_key"] for t in complete} == {s.key for s in specs}


def test_rerun_skips_done_runs_and_retries_failed_ones(tmp_path, monkeypatch):
    specs = cheap_grid(2)
    broken = specs[3].key
    calls: list[str] = []
    real = grid.execute

    def flaky(spec, context=None):
        calls.append(spec.key)
        if spec.key == broken:
            raise RuntimeError("simulated crash")
        return real(spec, context)

    monkeypatch.setattr(grid, "execute", flaky)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run_grid(specs, tmp_path, "t_b", progress=False)
    done_before = set(collect(specs, tmp_path, default_storage(tmp_path), "t_b"))
    assert broken not in done_before
    calls.clear()
    monkeypatch.setattr(
        grid, "execute", lambda spec, context=None: calls.append(spec.key) or real(spec, context)
    )
    records = run_grid(specs, tmp_path, "t_b", progress=False)
    assert sorted(records) == sorted(s.key for s in specs)
    # Nothing done before is recomputed; the failed run (a FAILED, hence "visited", grid
    # point for GridSampler) is re-enqueued and done once.
    assert broken in calls
    assert not set(calls) & done_before
    assert len(calls) == len(set(calls))
    calls.clear()
    run_grid(specs, tmp_path, "t_b", progress=False)
    assert calls == []


def test_half_written_files_are_not_results(tmp_path, monkeypatch):
    specs = cheap_grid(1)
    runs = tmp_path / "runs"
    runs.mkdir()
    (runs / ".tmp-crashed.json").write_text('{"key": "' + specs[0].key)  # a crash mid-write
    calls: list[str] = []
    real = grid.execute
    monkeypatch.setattr(
        grid, "execute", lambda spec, context=None: calls.append(spec.key) or real(spec, context)
    )
    records = run_grid(specs, tmp_path, "t_b", progress=False)
    assert sorted(calls) == sorted(s.key for s in specs)
    assert sorted(records) == sorted(s.key for s in specs)


def test_write_record_is_first_wins_and_atomic(tmp_path):
    first = {"key": "a|b", "average_reward": 1.0}
    assert write_record(tmp_path, first)
    assert not write_record(tmp_path, {"key": "a|b", "average_reward": 2.0})
    assert read_local_record(tmp_path, "a|b") == first
    assert [p.name for p in (tmp_path / "runs").iterdir() if p.name.startswith(".")] == []
    assert json.loads(next((tmp_path / "runs").glob("*.json")).read_text()) == first


def test_bad_arguments(tmp_path):
    specs = cheap_grid(1)
    with pytest.raises(ValueError, match="n_jobs"):
        run_grid(specs, tmp_path, n_jobs=0)
    with pytest.raises(ValueError, match="unique"):
        run_grid(specs + specs[:1], tmp_path)


def test_study_name_depends_on_the_grid():
    assert study_name("t_b", cheap_grid(2)) != study_name("t_b", cheap_grid(3))
    assert study_name("t_b", cheap_grid(2)) == study_name("t_b", cheap_grid(2))


def test_a_trial_two_local_workers_popped_runs_once_and_the_second_carries_on(
    tmp_path, monkeypatch
):
    """Two workers can pop one re-queued trial of a SQLite storage at the same moment: the
    first runs it, the second leaves it untold (it would fail "Cannot tell a COMPLETE trial"
    and stop) and goes on with the next trial."""
    specs = cheap_grid(1)
    storage = default_storage(tmp_path)
    study = grid._load_or_create(study_name("t_b", specs), storage, len(specs))
    calls: list[str] = []
    real = grid.execute
    monkeypatch.setattr(
        grid, "execute", lambda spec, context=None: calls.append(spec.key) or real(spec, context)
    )
    objective = grid._Objective(specs, tmp_path, heartbeat=False)
    trial = study.ask()
    objective(trial)  # the first worker's run
    assert len(calls) == 1
    with pytest.raises(grid._TakenElsewhere):
        objective(trial)  # the second worker holds the same trial
    assert len(calls) == 1
    # Optuna's optimize passes the claim on untold; the worker loop takes the next trial.
    taken = []

    def second_worker(trial: optuna.Trial) -> float:
        if not taken:
            taken.append(trial.number)
            raise grid._TakenElsewhere
        trial.study.stop()
        return 0.0

    grid._optimize(study, second_worker)
    states = {t.number: t.state for t in study.trials}
    assert states[taken[0]] == optuna.trial.TrialState.RUNNING  # left to its first worker
    assert list(states.values()).count(optuna.trial.TrialState.COMPLETE) == 1


def test_a_study_made_again_under_its_name_claims_its_trials_afresh(tmp_path):
    """Claims are keyed by the study instance: a grid started over (its database deleted)
    reuses trial ids, and none of them is taken by the old claims."""
    specs = cheap_grid(1)
    storage = default_storage(tmp_path)
    first = grid._load_or_create(study_name("t_b", specs), storage, len(specs))
    grid_id = first.user_attrs[grid.GRID_ID_ATTR]
    trial_id = first.ask()._trial_id
    assert grid.claim_trial(grid_id, trial_id) and not grid.claim_trial(grid_id, trial_id)
    again = grid._load_or_create(study_name("t_b", specs), storage, len(specs))
    assert again.user_attrs[grid.GRID_ID_ATTR] == grid_id  # the same study: the same id
    (tmp_path / "grid.db").unlink()
    fresh = grid._load_or_create(study_name("t_b", specs), storage, len(specs))
    assert fresh.user_attrs[grid.GRID_ID_ATTR] != grid_id
    assert grid.claim_trial(fresh.user_attrs[grid.GRID_ID_ATTR], fresh.ask()._trial_id)
