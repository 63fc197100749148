"""``sb3-d3ql reproduce``: grids, outputs, the exact reference, resume and the CLI."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest

from envs import UAVConfig
from sb3_d3ql.cli import COMMANDS
from sb3_d3ql.cli import main as cli_main
from sb3_d3ql.experiments import grid, reproduce, runners, transfer
from sb3_d3ql.experiments.presets import PRESETS, SWEEP_AXES, Preset, get_preset, sweep_config
from sb3_d3ql.experiments.reproduce import build_grid, run_experiment
from sb3_d3ql.experiments.runners import ALGORITHMS, RunSpec, execute
from sb3_d3ql.experiments.tables import COLUMNS, policy_table

PNG = b"\x89PNG\r\n\x1a\n"
TINY = Preset(
    name="tiny",
    train_steps=600,
    eval_slots=800,
    seeds=(0,),
    curve_points=3,
    curve_eval_slots=200,
    policy_slots=60,
    sweeps={"t_b": (5, 50), "v_r": (1, 10), "p3": (0.1, 1.0), "E": (100, 1000)},
    hyperparameters={"d3ql": {"learning_starts": 100, "buffer_size": 2_000}},
)
REFERENCES = ["lowest", "middle", "highest", "optimum"]


@pytest.mark.parametrize(
    ("sweep", "value", "field", "expected"),
    [("t_b", 25, "t_b", 25), ("v_r", 4, "v_r", 4.0), ("E", 700, "E", 700),
     ("p3", 0.9, "p", (0.1, 0.25, 0.9, 0.15))],
)  # fmt: skip
def test_sweep_configs_change_one_parameter_of_m_s(sweep, value, field, expected):
    config = sweep_config(sweep, value)
    assert getattr(config, field) == expected
    base = UAVConfig.source()
    assert config.replace(**{field: getattr(base, field)}) == base


def test_bad_presets_and_sweeps_name_the_accepted_values():
    with pytest.raises(ValueError, match="quick"):
        get_preset("huge")
    with pytest.raises(ValueError, match="t_b"):
        sweep_config("w9", 1.0)
    with pytest.raises(ValueError, match="train_steps"):
        TINY.replace(train_steps=0)
    with pytest.raises(ValueError, match="seeds"):
        TINY.replace(seeds=())
    with pytest.raises(ValueError, match="experiment"):
        build_grid("fig99", TINY)


def test_grids_cover_every_setting_algorithm_and_seed():
    preset = PRESETS["paper"]
    for sweep in SWEEP_AXES:
        specs = build_grid(sweep, preset)
        keys = [s.key for s in specs]
        assert len(set(keys)) == len(keys)
        assert {s.value for s in specs} == {float(v) for v in preset.sweeps[sweep]}
        assert {s.algorithm for s in specs if ALGORITHMS[s.algorithm].learner} == {
            "d3ql",
            "d3ql_tl",
        }
        for name in ("d3ql", "d3ql_tl"):
            runs = [s for s in specs if s.algorithm == name]
            assert len(runs) == len(preset.sweeps[sweep]) * len(preset.sweep_seed_list) >= 20
        d3ql = {s.train_key for s in specs if s.algorithm == "d3ql"}
        for s in specs:
            if s.algorithm == "d3ql":
                assert s.budget == preset.sweep_steps == 150_000
            elif s.algorithm == "d3ql_tl":
                # Its source is the sweep's own D3QL run of the same setting and seed.
                assert s.budget == preset.sweep_tl_steps == 75_000
                assert runners.tl_source(s).train_key in d3ql
            else:
                assert s.budget == 0
    convergence = build_grid("convergence", preset)
    assert all(s.curve_points == preset.curve_points for s in convergence if s.budget)
    # Fig. 6b's D3QL-TL is the convergence run itself (same key: trained once).
    policy = build_grid("policy", preset)
    assert {s.key for s in policy if s.algorithm == "d3ql_tl"} <= {s.key for s in convergence}


def test_the_full_preset_gives_every_learner_the_papers_budget_and_five_seeds():
    preset = PRESETS["full"]
    seeds = {10, 11, 12, 13, 14}
    for sweep in SWEEP_AXES:
        learners = [s for s in build_grid(sweep, preset) if ALGORITHMS[s.algorithm].learner]
        assert {s.budget for s in learners} == {150_000}
        for name in ("d3ql", "d3ql_tl"):
            for value in preset.sweeps[sweep]:
                runs = [s for s in learners if s.algorithm == name and s.value == float(value)]
                assert {s.seed for s in runs} == seeds
    for experiment in ("convergence", "ablation"):
        learners = [s for s in build_grid(experiment, preset) if s.budget]
        assert {s.budget for s in learners} == {150_000}
        assert {s.seed for s in learners} == seeds
    for scenario in transfer.SCENARIOS:
        for runs in transfer.build_grid(scenario, preset).values():
            assert {s.budget for s in runs} == {150_000}
            assert {s.seed for s in runs} == seeds


@pytest.mark.slow
def test_sweep_outputs_and_the_exact_optimum_as_the_upper_line(tmp_path):
    result = run_experiment("t_b", TINY, tmp_path, algorithms=REFERENCES, progress=False)
    assert set(result) == {"records", "pending", "files"} and result["pending"] == []
    runs = pd.read_csv(tmp_path / "t_b.csv")
    assert list(runs.columns) == list(COLUMNS)
    assert len(runs) == len(TINY.sweeps["t_b"]) * len(REFERENCES)
    assert runs["key"].is_unique
    assert (tmp_path / "fig7_t_b.png").read_bytes().startswith(PNG)
    summary = (tmp_path / "t_b.md").read_text()
    assert "exact optimum" in summary and "t_b=50" in summary
    optimum = runs[runs["algorithm"] == "optimum"].set_index("value")
    for _, row in runs[runs["algorithm"] != "optimum"].iterrows():
        assert row["average_reward"] < optimum.loc[row["value"], "exact_gain"]
    # The paper's Fig. 7 claim holds exactly for the optimum: a longer replacement, less reward.
    assert optimum.loc[5.0, "exact_gain"] > optimum.loc[50.0, "exact_gain"]
    # Rerun: nothing is recomputed.
    calls = []
    real = grid.execute
    grid_execute = lambda spec, context=None: calls.append(spec) or real(spec, context)  # noqa: E731
    try:
        grid.execute = grid_execute
        again = run_experiment("t_b", TINY, tmp_path, algorithms=REFERENCES, progress=False)
    finally:
        grid.execute = real
    assert calls == [] and again["records"].keys() == result["records"].keys()


def test_unknown_algorithms_are_refused_naming_the_accepted_ones(tmp_path, capsys):
    accepted = sorted(ALGORITHMS)
    with pytest.raises(ValueError, match="unknown algorithm 'future'") as error:
        build_grid("E", TINY, ["lowest", "future"])
    assert all(repr(name) in str(error.value) for name in accepted)
    with pytest.raises(ValueError, match="unknown algorithm 'future'"):
        run_experiment("E", TINY, tmp_path, algorithms=["future"], progress=False)
    assert not (tmp_path / "E.csv").exists()
    with pytest.raises(SystemExit):
        cli_main(["reproduce", "E", "--out", str(tmp_path), "--algorithms", "future"])
    message = capsys.readouterr().err
    assert "invalid choice: 'future'" in message
    assert all(name in message for name in accepted)
    assert not (tmp_path / "E.csv").exists()


def test_every_algorithm_of_an_experiment_is_run(tmp_path, monkeypatch):
    # A table entry is run like the built-in ones (no availability filter in between).
    extra = runners.Algorithm("lowest_again", "lowest speed again", runners._fixed("lowest"))
    monkeypatch.setitem(ALGORITHMS, "lowest_again", extra)
    monkeypatch.setattr(reproduce, "FIXED_SPEEDS", ("lowest_again", "lowest"))
    result = run_experiment("E", TINY, tmp_path, algorithms=["lowest_again", "lowest"],
                            progress=False)  # fmt: skip
    assert result["pending"] == []
    runs = pd.read_csv(tmp_path / "E.csv")
    assert sorted(runs["algorithm"]) == sorted(["lowest", "lowest_again"] * len(TINY.sweeps["E"]))
    rewards = runs.groupby("algorithm")["average_reward"].apply(list)
    assert rewards["lowest"] == rewards["lowest_again"]


def test_learner_run_records_its_curve_and_a_consistent_trace(tmp_path):
    spec = RunSpec("convergence", "d3ql", 0, budget=600, eval_slots=500, curve_points=3,
                   curve_eval_slots=100, trace_slots=80,
                   hyperparameters=(("buffer_size", 2000), ("learning_starts", 100)))  # fmt: skip
    record = execute(spec, runners.RunContext(tmp_path))
    slots = [slot for slot, _ in record["curve"]]
    # Every 300 training slots from slot 0; a decision of the zoo entry may pass a mark: a
    # 15-m decision at the lowest speed (1 m/slot), or a return and its replacement.
    longest = max(15, int(spec.config().model.t_e.max()))
    assert len(slots) == 3 and slots[0] == 0
    assert 300 <= slots[1] < 300 + longest and 600 <= slots[2] < 600 + longest
    assert record["budget"] == 600 and record["key"] == spec.key
    trace = record["trace"]
    assert [row["slot"] for row in trace] == list(range(80))
    config = spec.config()
    cost = dict(zip(config.speeds, config.costs, strict=True))
    for now, nxt in itertools.pairwise(trace):
        if now["speed"] and nxt["energy"] >= 0:
            assert nxt["energy"] == max(now["energy"] - cost[now["speed"]], 0)


def test_the_trace_threads_the_policys_state_as_the_evaluation_does():
    class Held:
        """Speed 1 on the first slot of an episode, then speed 2 (its state says so)."""

        def predict(self, obs, state=None, episode_start=None, deterministic=False):
            fresh = state is None or bool(np.asarray(episode_start).any())
            return np.array([1 if fresh else 2]), ("held",)

    trace = runners.policy_trace(Held(), UAVConfig.source(), 5, seed=0)
    assert [row["action"] for row in trace] == [1, 2, 2, 2, 2]


def test_policy_trace_of_the_optimum_returns_near_the_station():
    spec = RunSpec("policy", "optimum", 0, eval_slots=500, trace_slots=400)
    trace = pd.DataFrame(execute(spec)["trace"])
    returns = trace[trace["voluntary_return"]]
    assert len(returns) >= 1
    distance = UAVConfig.source().model.distance
    assert all(distance[s] <= 5.0 for s in returns["position"])
    assert (trace.loc[trace["energy"] < 0, "speed"] == 0).all()
    # Fig. 6b's table: the speed per zone and the first returns, read from the trace.
    table = policy_table(trace.assign(algorithm="optimum"))
    row = next(line for line in table.splitlines() if line.startswith("| exact optimum"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    flying = trace[trace["speed"] > 0]
    for zone in range(4):
        speeds = flying.loc[flying["zone"] == zone, "speed"]
        assert cells[1 + zone].split(", ")[0] == str(int(speeds.mode().iloc[0]))
    first = returns.iloc[0]
    assert f"slot {first.slot} at {first.position} m, energy {first.energy} (chosen)" in cells[5]


def test_cli_has_reproduce_and_rejects_bad_input(tmp_path, capsys):
    assert "reproduce" in COMMANDS
    with pytest.raises(SystemExit):
        cli_main(["reproduce", "fig99"])
    with pytest.raises(SystemExit):
        cli_main(["reproduce", "E", "--n-jobs", "0", "--out", str(tmp_path)])
    code = cli_main(["reproduce", "discount", "--eval-slots", "300", "--out", str(tmp_path),
                     "--algorithms", "lowest", "optimum", "--no-progress"])  # fmt: skip
    assert code == 0
    runs = pd.read_csv(tmp_path / "discount.csv")
    assert sorted(runs["algorithm"]) == ["lowest", "optimum"]
    assert (tmp_path / "discount.png").read_bytes().startswith(PNG)


def test_transfer_runs_both_scenarios_of_the_transfer_module(tmp_path, monkeypatch):
    import sb3_d3ql.experiments.transfer as transfer

    calls = []

    def fake(scenario, preset, out, storage, n_jobs, progress, report_only, algorithms=None):
        calls.append((scenario, out, n_jobs, report_only))
        return {"records": {f"k{scenario}": {}}, "pending": [], "files": [out / f"{scenario}"]}

    monkeypatch.setattr(transfer, "run_scenario", fake)
    result = run_experiment("transfer", TINY, tmp_path, n_jobs=2, report_only=True)
    assert calls == [(1, tmp_path, 2, True), (2, tmp_path, 2, True)]
    assert sorted(result["records"]) == ["k1", "k2"]
    assert result["files"] == [tmp_path / "1", tmp_path / "2"]


def test_report_only_runs_nothing_and_lists_what_is_pending(tmp_path, monkeypatch):
    def forbidden(spec, context=None):
        raise AssertionError("report_only must not run anything")

    kwargs = {"algorithms": ["lowest"], "progress": False}
    monkeypatch.setattr(grid, "execute", forbidden)
    empty = run_experiment("E", TINY, tmp_path, report_only=True, **kwargs)
    assert len(empty["pending"]) == len(TINY.sweeps["E"]) and empty["records"] == {}
    assert "without a result" in (tmp_path / "E.md").read_text()
    monkeypatch.undo()
    done = run_experiment("E", TINY, tmp_path, **kwargs)
    monkeypatch.setattr(grid, "execute", forbidden)
    again = run_experiment("E", TINY, tmp_path, report_only=True, **kwargs)
    assert again["pending"] == [] and again["records"].keys() == done["records"].keys()
    assert len(pd.read_csv(tmp_path / "E.csv")) == len(TINY.sweeps["E"])


def test_the_sweep_summary_gives_each_learners_ratio_and_names_the_failures():
    from sb3_d3ql.experiments.tables import ratio_table

    rows = [
        ("t_b=5", 5.0, "optimum", 0, 0.60, 0.50),
        ("t_b=5", 5.0, "d3ql", 0, 0.48, None),
        ("t_b=5", 5.0, "d3ql", 1, 0.40, None),
        ("t_b=50", 50.0, "optimum", 0, 0.30, 0.25),
        ("t_b=50", 50.0, "d3ql", 0, 0.25, None),
        ("t_b=50", 50.0, "d3ql", 1, 0.24, None),
    ]
    runs = pd.DataFrame(
        rows, columns=["setting", "value", "algorithm", "seed", "average_reward", "exact_gain"]
    )
    table = ratio_table(runs, ["d3ql", "d3ql_tl"])
    assert "| t_b=5 | 0.5000 | 0.880 (0.800..0.960, n=2) **<0.9** |" in table
    assert "| t_b=50 | 0.2500 | 0.980 (0.960..1.000, n=2) |" in table
    assert "Median ratio below 0.9: D3QL at t_b=5 (0.880)." in table
    assert "D3QL-TL" not in table  # no runs: no column


def test_the_ablation_grid_runs_each_variant_under_its_own_key():
    from sb3_d3ql.experiments.runners import ABLATIONS

    specs = reproduce.build_grid("ablation", PRESETS["paper"])
    learners = [s for s in specs if s.algorithm not in reproduce.OPTIMA]
    assert {s.algorithm for s in learners} == {"d3ql", *ABLATIONS}
    assert len({s.train_key for s in learners}) == len(learners)  # no variant shares a model
    assert {s.seed for s in learners} == set(PRESETS["paper"].seeds)
    paper = next(s for s in learners if s.algorithm == "d3ql_paper")
    overrides = ALGORITHMS["d3ql_paper"].overrides(paper)
    assert overrides["gamma"] == 0.9 and overrides["n_timesteps"] == paper.budget
    assert not any("DecisionWrapper" in str(w) for w in overrides["env_wrapper"])
    # The paper's rewards as they are and one gradient step per slot: no rate, no steps per slot.
    assert overrides["reward_centering"] is False and overrides["gradient_steps"] == 1
    assert not any("RewardRate" in str(c) or "PerSlot" in str(c) for c in overrides["callback"])
    assert any("StopTrainingOnSlotBudget" in str(c) for c in overrides["callback"])


def test_the_paired_table_gives_each_variant_its_interval_and_verdict():
    import pandas as pd

    from sb3_d3ql.experiments.tables import paired_table

    rows = [{"algorithm": "optimum", "seed": 0, "average_reward": 0.5, "exact_gain": 0.5}]
    seeds = [(0.48, 0.40, 0.49), (0.47, 0.41, 0.46), (0.49, 0.42, 0.47), (0.48, 0.40, 0.49)]
    for seed, (d3ql, worse, tie) in enumerate(seeds):
        rows += [
            {"algorithm": "d3ql", "seed": seed, "average_reward": d3ql, "exact_gain": None},
            {
                "algorithm": "dueling_only",
                "seed": seed,
                "average_reward": worse,
                "exact_gain": None,
            },
            {"algorithm": "d3ql_uniform", "seed": seed, "average_reward": tie, "exact_gain": None},
        ]
    table = paired_table(pd.DataFrame(rows), "d3ql", ["dueling_only", "d3ql_uniform"])
    lines = {line.split("|")[1].strip(): line for line in table.splitlines()[2:]}
    assert lines["dueling only (max target)"].rstrip(" |").endswith("holds")
    assert lines["D3QL, uniform replay"].rstrip(" |").endswith("inconclusive")
    assert "0.960" in lines["D3QL"]  # the median ratio 0.48 / 0.5


def test_the_sweep_paired_table_judges_each_setting_by_its_paired_interval():
    import pandas as pd

    from sb3_d3ql.experiments.tables import sweep_paired_table

    rows = []
    # t_b=5: D3QL-TL above on every seed (holds); t_b=50: below on every seed (does not
    # reproduce); t_b=30: above on some seeds and below on others (inconclusive).
    by_setting = {
        ("t_b=5", 5): [(0.45, 0.40), (0.46, 0.40), (0.44, 0.41)],
        ("t_b=30", 30): [(0.45, 0.40), (0.38, 0.44), (0.42, 0.41)],
        ("t_b=50", 50): [(0.30, 0.40), (0.31, 0.40), (0.29, 0.41)],
    }
    for (setting, value), seeds in by_setting.items():
        at = {"setting": setting, "value": value}
        rows.append({**at, "algorithm": "optimum", "seed": 0, "average_reward": 0.5,
                     "exact_gain": 0.5})  # fmt: skip
        for seed, (tl, d3ql) in enumerate(seeds):
            for algorithm, reward in (("d3ql_tl", tl), ("d3ql", d3ql)):
                rows.append({**at, "algorithm": algorithm, "seed": seed,
                             "average_reward": reward, "exact_gain": None})  # fmt: skip
    table = sweep_paired_table(pd.DataFrame(rows), "d3ql_tl", "d3ql")
    lines = {line.split("|")[1].strip(): line for line in table.splitlines()[2:] if "|" in line}
    assert [*lines] == ["t_b=5", "t_b=30", "t_b=50"]  # in sweep order
    assert lines["t_b=5"].rstrip(" |").endswith("holds")
    assert lines["t_b=30"].rstrip(" |").endswith("inconclusive")
    assert lines["t_b=50"].rstrip(" |").endswith("does not reproduce")
    assert "| 3 | 0.900 | 0.800 | +0.093 [" in lines["t_b=5"]  # n, medians, mean difference
    assert "holds at 1, does not reproduce at 1, inconclusive at 1 of 3 settings" in table


def test_the_setting_table_gives_each_learner_its_seeds_slots_and_time():
    import pandas as pd

    from sb3_d3ql.experiments.tables import setting_table

    base = {"setting": "p3=0.1", "value": 0.1}
    rows = [{**base, "algorithm": "optimum", "seed": 0, "average_reward": 0.4,
             "exact_gain": 0.4, "training_slots": None, "train_seconds": None}]  # fmt: skip
    for seed, (reward, slots, seconds) in enumerate(
        [(0.38, 150_002, 140.0), (0.32, 150_010, 160.0), (0.39, 150_004, None)]
    ):
        rows.append({**base, "algorithm": "d3ql", "seed": seed, "average_reward": reward,
                     "exact_gain": None, "training_slots": slots,
                     "train_seconds": seconds})  # fmt: skip
    table = setting_table(pd.DataFrame(rows), ["d3ql", "d3ql_tl"])
    # median 0.95 but one seed at 0.8: not learned
    assert table.splitlines()[2] == "| p3=0.1 | D3QL | 3 | 0.950 | 0.800 | 2 | 150004 | 150 | no |"
    assert len(table.splitlines()) == 3  # no D3QL-TL runs: no row; one setting: no count
    rows[1]["average_reward"], rows[2]["average_reward"] = 0.382, 0.361  # every seed >= 0.9
    table = setting_table(pd.DataFrame(rows), ["d3ql"])
    assert table.splitlines()[2] == "| p3=0.1 | D3QL | 3 | 0.955 | 0.902 | 3 | 150004 | 150 | yes |"
    rows[1]["average_reward"] = 0.37  # and the median below 0.95
    table = setting_table(pd.DataFrame(rows), ["d3ql"])
    assert table.splitlines()[2] == "| p3=0.1 | D3QL | 3 | 0.925 | 0.902 | 3 | 150004 | 150 | no |"
    # Over two settings a count line per learner; over one, none.
    other = [{**r, "setting": "p3=0.2", "value": 0.2} for r in rows]
    lines = setting_table(pd.DataFrame(rows + other), ["d3ql"]).splitlines()
    assert lines[-1] == "Median >= 0.95 and every seed >= 0.9: D3QL at 0 of 2."
    assert len(setting_table(pd.DataFrame(rows), ["d3ql"]).splitlines()) == 3


def test_the_curve_paired_table_compares_the_learners_at_the_nearest_evaluation():
    import pandas as pd

    from sb3_d3ql.experiments.tables import curve_paired_table

    rows = []
    # D3QL-TL is ahead at the first evaluation on every seed, level with D3QL at the last.
    for seed, (early, late) in enumerate([(0.30, 0.45), (0.32, 0.46), (0.29, 0.44)]):
        for algorithm, rewards in (("d3ql_tl", (0.1, early, late)), ("d3ql", (0.1, 0.0, late))):
            for point, (slots, reward) in enumerate(zip((0, 10_010, 20_003), rewards, strict=True)):
                rows.append({"algorithm": algorithm, "seed": seed, "point": point,
                             "slots": slots, "average_reward": reward})  # fmt: skip
    table = curve_paired_table(pd.DataFrame(rows), 0.5, "d3ql_tl", ["d3ql"], (10_000, 20_000))
    lines = table.splitlines()[2:]
    assert [line.split("|")[1].strip() for line in lines] == ["10010", "20003"]
    assert "| D3QL | 0.000 | 0.607 | -0.607 [" in lines[0] and lines[0].endswith("| holds |")
    assert "| +0.000 [+0.000, +0.000] | inconclusive |" in lines[1]


def test_the_curve_to_end_table_says_whether_a_learner_has_converged():
    import pandas as pd

    from sb3_d3ql.experiments.tables import curve_to_end_table

    rows = []
    # Far below its end at 1e4 slots on every seed; level with it at 2e4 (+-0.01).
    for seed, (first, second, last) in enumerate([(0.1, 0.46, 0.45), (0.2, 0.44, 0.45),
                                                  (0.1, 0.455, 0.45)]):  # fmt: skip
        for point, (slots, reward) in enumerate(
            zip((10_000, 20_000, 30_000), (first, second, last), strict=True)
        ):
            rows.append({"algorithm": "d3ql_tl", "seed": seed, "point": point, "slots": slots,
                         "average_reward": reward})  # fmt: skip
    table = curve_to_end_table(pd.DataFrame(rows), 0.5, "d3ql_tl", (10_000, 20_000, 30_000))
    lines = table.splitlines()[2:]
    assert len(lines) == 2  # the last evaluation is the reference, not a row
    assert lines[0].startswith("| 10000 | 0.267 | 0.900 | -0.633 [")
    assert lines[0].endswith("| does not reproduce |")
    assert lines[1].endswith("| inconclusive |")  # level: the rule cannot say "holds"


def test_the_full_preset_has_the_from_first_step_control_in_fig6a():
    full = reproduce.build_grid("convergence", PRESETS["full"])
    paper = reproduce.build_grid("convergence", PRESETS["paper"])
    assert {s.seed for s in full if s.algorithm == "d3ql_from_start"} == set(PRESETS["full"].seeds)
    assert not any(s.algorithm == "d3ql_from_start" for s in paper)
    # A control that is already a learner of the figure adds no second run.
    twice = PRESETS["full"].replace(convergence_controls=("d3ql", "d3ql_from_start"))
    assert [s.key for s in reproduce.build_grid("convergence", twice)] == [s.key for s in full]
    # The control shares its training with the ablation's run of the same seed.
    ablation = reproduce.build_grid("ablation", PRESETS["full"], ["d3ql_from_start"])
    assert {s.train_key for s in full if s.algorithm == "d3ql_from_start"} == {
        s.train_key for s in ablation
    }


def test_the_trend_table_pairs_the_first_and_last_settings_by_seed():
    import pandas as pd

    from sb3_d3ql.experiments.tables import trend_table

    rows = [{"setting": "E=300", "value": 300, "algorithm": "lowest", "seed": 0,
             "average_reward": 0.5}]  # fmt: skip
    for setting, value, rewards in (("E=100", 100, (0.20, 0.22, 0.19)),
                                    ("E=200", 200, (0.9, 0.9, 0.9)),
                                    ("E=300", 300, (0.60, 0.61, 0.60))):  # fmt: skip
        rows += [{"setting": setting, "value": value, "algorithm": "d3ql", "seed": seed,
                  "average_reward": r, "throughput": 0.5 - r / 2}
                 for seed, r in enumerate(rewards)]  # fmt: skip
    lines = trend_table(pd.DataFrame(rows), ["lowest", "d3ql"]).splitlines()
    assert lines[0] == "| policy | runs | at E=100 | at E=300 | E=300 minus E=100 [95% interval] |"
    assert lines[2].startswith("| D3QL | 3 | 0.2033 | 0.6033 | +0.4000 [+0.3")
    assert len(lines) == 3  # the lowest speed has no run at E=100: no row
    lines = trend_table(pd.DataFrame(rows), ["d3ql"], metric="throughput").splitlines()
    assert lines[2].startswith("| D3QL | 3 | 0.3983 | 0.1983 | -0.2000 [-0.2")


def test_the_model_figures_are_drawn_from_the_config(tmp_path):
    from sb3_d3ql.experiments import plots

    result = reproduce.run_experiment("model", PRESETS["quick"], tmp_path)
    assert [p.name for p in result["files"]] == ["fig4_return_reward.png", "fig5_scenarios.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in result["files"])
    # Fig. 4 is eq. 4 of the config: another floor draws another picture.
    plots.plot_return_reward(UAVConfig.source(r_b_floor=-3.0), tmp_path / "other.png")
    assert (tmp_path / "other.png").read_bytes() != result["files"][0].read_bytes()


def test_the_cycle_strip_shows_each_policy_up_to_its_first_return(tmp_path, monkeypatch):
    import pandas as pd

    import envs.rendering
    from sb3_d3ql.experiments import plots

    shown = []

    def render(env, size_px=400):
        shown.append(env.state)
        return np.zeros((8, 8, 3), dtype=np.uint8)

    monkeypatch.setattr(envs.rendering, "render_frame", render)
    rows = [{"algorithm": "optimum", "slot": t, "position": 2 * t, "energy": 300 - t, "speed": 2,
             "voluntary_return": t == 50, "forced_return": False} for t in range(100)]  # fmt: skip
    path = plots.plot_cycle_strip(pd.DataFrame(rows), UAVConfig.source(), tmp_path / "s.png", 6)
    assert path.read_bytes()[:4] == b"\x89PNG"
    # Six frames from slot 0 to the first return (slot 50), at the traced states.
    assert [s[:2] for s in shown] == [(2 * t, 300 - t) for t in (0, 10, 20, 30, 40, 50)]


def test_the_run_table_lists_every_learner_run_with_its_ratio_and_behaviour():
    import pandas as pd

    from sb3_d3ql.experiments.tables import run_table

    def row(setting, value, algorithm, seed, reward, exact=None, returns=(3, 1)):
        return {"setting": setting, "value": value, "algorithm": algorithm, "seed": seed,
                "average_reward": reward, "exact_gain": exact, "throughput": 0.25,
                "energy_per_slot": 1.5, "voluntary_returns": returns[0],
                "forced_returns": returns[1], "mean_energy_at_return": 12.0}  # fmt: skip

    rows = [row("p3=0.5", 0.5, "optimum", 0, 0.5, exact=0.5), row("p3=0.1", 0.1, "optimum", 0,
            0.4, exact=0.4), row("p3=0.5", 0.5, "d3ql", 11, 0.45), row("p3=0.5", 0.5, "d3ql",
            10, 0.4), row("p3=0.1", 0.1, "d3ql_tl", 10, 0.3, returns=(0, 7)),
            row("p3=0.1", 0.1, "lowest", 10, 0.2)]  # fmt: skip
    lines = run_table(pd.DataFrame(rows), ["d3ql", "d3ql_tl"]).splitlines()[2:]
    # Sweep order, then learner, then seed; fixed speeds and the optimum are not learners.
    assert lines == [
        "| p3=0.1 | D3QL-TL | 10 | 0.750 | 0.3000 | 0.2500 | 1.5000 | 0/7 | 12.0 |",
        "| p3=0.5 | D3QL | 10 | 0.800 | 0.4000 | 0.2500 | 1.5000 | 3/1 | 12.0 |",
        "| p3=0.5 | D3QL | 11 | 0.900 | 0.4500 | 0.2500 | 1.5000 | 3/1 | 12.0 |",
    ]
    assert run_table(pd.DataFrame(rows[2:]), ["d3ql"]) == ""  # no exact optimum: no ratios


def test_runs_recorded_under_another_zoo_entry_are_found_by_their_key(tmp_path):
    stored = "E|E=100|d3ql|seed0|steps10|eval5|zooaaaa|variant1"
    grid.write_record(tmp_path, {"key": stored, "average_reward": 0.1})
    grid.write_record(tmp_path, {"key": "E|E=300|d3ql|seed0|steps10|eval5|zoobbbb"})
    wanted = [
        "E|E=100|d3ql|seed0|steps10|eval5|zoobbbb|variant1",  # the same run, another entry
        "E|E=100|d3ql|seed1|steps10|eval5|zoobbbb|variant1",  # another seed: not recorded
        "E|E=300|d3ql|seed0|steps10|eval5|zoobbbb",  # recorded under this very key
    ]
    assert grid.other_entry_records(tmp_path, wanted) == {wanted[0]: stored}


def test_report_only_leaves_outputs_made_from_another_entrys_records_alone(tmp_path, capsys):
    """A report with the shipped entries into a folder of records made with other entries would
    drop those runs from the summaries: the summaries are kept, and the command says why."""
    argv = ["reproduce", "E", "--out", str(tmp_path), "--algorithms", "d3ql", "--no-progress"]
    spec = build_grid("E", get_preset("quick"), ["d3ql"])[0]
    grid.write_record(tmp_path, {"key": spec.key.replace("zoo", "zooold"), "average_reward": 1})
    (tmp_path / "E.md").write_text("made from the old entry's records\n")
    assert cli_main([*argv, "--report-only"]) == 1
    assert (tmp_path / "E.md").read_text() == "made from the old entry's records\n"
    assert "the outputs were not written" in capsys.readouterr().err


def test_a_grid_into_a_folder_that_keeps_other_entries_refuses_to_train_with_the_entries_in_use(
    tmp_path, monkeypatch, capsys
):
    """A committed result set keeps the entries of its runs in ``OUT/zoo_configs``: its command
    with other entries in use would train runs of those entries into the set."""
    import shutil

    import yaml

    from sb3_d3ql import zoo

    argv = ["reproduce", "E", "--out", str(tmp_path), "--algorithms", "d3ql", "--no-progress"]
    keys = [s.key for s in build_grid("E", get_preset("quick"), ["d3ql"])]
    kept = tmp_path / "zoo_configs"
    shutil.copytree(zoo.config_dir(), kept)
    entries = yaml.safe_load((kept / "d3ql.yml").read_text())
    entries["UAVDataCollection-v0"]["learning_rate"] = 1e-3  # the set's own entry
    (kept / "d3ql.yml").write_text(yaml.safe_dump(entries))
    (tmp_path / "E.md").write_text("made from the kept entry's records\n")
    with pytest.raises(SystemExit) as exit_:
        cli_main(argv)  # no record yet: every run would be new, with the entry in use
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f"{len(keys)} of these runs would train with zoo entries" in err
    assert f"SB3_D3QL_ZOO_CONFIGS={kept}" in err and "another --out" in err
    assert (tmp_path / "E.md").read_text() == "made from the kept entry's records\n"
    assert not (tmp_path / "runs").exists()  # nothing trained
    # With the kept entries in use, with a copy of the entries in use kept, or with nothing
    # kept, the runs go ahead.
    monkeypatch.setenv("SB3_D3QL_ZOO_CONFIGS", str(kept))
    grid.check_kept_entries(
        tmp_path, [s.key for s in build_grid("E", get_preset("quick"), ["d3ql"])]
    )
    monkeypatch.delenv("SB3_D3QL_ZOO_CONFIGS")
    shutil.copy(zoo.config_dir() / "d3ql.yml", kept / "d3ql.yml")
    grid.check_kept_entries(tmp_path, keys)
    shutil.rmtree(kept)
    grid.check_kept_entries(tmp_path, keys)
    # A run without a zoo entry (a fixed speed) trains into any folder.
    kept.mkdir()
    grid.check_kept_entries(
        tmp_path, [s.key for s in build_grid("E", get_preset("quick"), ["lowest"])]
    )


def test_report_only_with_another_preset_leaves_the_outputs_of_the_runs_made(tmp_path, capsys):
    """``--report-only`` without the ``--preset`` the runs were made with (the default is
    ``quick``) finds none of its runs: it leaves the outputs of those runs as they are."""
    paper = build_grid("E", get_preset("paper"), ["lowest"])
    for spec in paper:
        grid.write_record(tmp_path, {"key": spec.key, "average_reward": 0.3})
    (tmp_path / "E.md").write_text("made from the paper preset's runs\n")
    argv = ["reproduce", "E", "--out", str(tmp_path), "--algorithms", "lowest", "--no-progress"]
    assert cli_main([*argv, "--report-only"]) == 1
    assert (tmp_path / "E.md").read_text() == "made from the paper preset's runs\n"
    assert "made with other flags (another --preset" in capsys.readouterr().err
    # One of two runs asked for recorded (one pending): a partial report is written.
    assert grid.withheld_outputs(tmp_path, ["x"], True, "E", 2) == {}


def test_report_only_with_pending_runs_exits_1_and_names_the_zoo_entries(
    tmp_path, monkeypatch, capsys
):
    key = "E|E=100|d3ql|seed0|steps10|eval5|zoobbbb"
    grid.write_record(tmp_path, {"key": key.replace("zoobbbb", "zooaaaa")})

    def partial(name, *args, **kwargs):
        return {"records": {}, "pending": [key], "files": []}

    monkeypatch.setattr(reproduce, "run_experiment", partial)
    argv = ["reproduce", "E", "--out", str(tmp_path), "--no-progress"]
    assert cli_main([*argv, "--report-only"]) == 1
    err = capsys.readouterr().err
    assert "1 run(s) pending" in err and "1 of them have records" in err
    assert "SB3_D3QL_ZOO_CONFIGS" in err
    assert cli_main(argv) == 1  # a run that leaves runs pending (failed ones) says so too
    monkeypatch.setattr(reproduce, "run_experiment", lambda *a, **k: {"pending": [], "files": []})
    assert cli_main(argv) == 0


def test_algorithms_that_an_experiment_does_not_run_are_a_parser_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli_main(["reproduce", "ablation", "--algorithms", "lowest", "--out", str(tmp_path)])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--algorithms lowest: ablation runs none of them; its algorithms: d3ql " in err
    assert not (tmp_path / "ablation.md").exists()


def test_seeds_and_budgets_reach_every_part_of_the_preset(tmp_path, monkeypatch, capsys):
    presets = []

    def run(name, preset, *args, **kwargs):
        presets.append(preset)
        return {"pending": [], "files": []}

    monkeypatch.setattr(reproduce, "run_experiment", run)
    argv = ["reproduce", "t_b", "--preset", "paper", "--out", str(tmp_path)]
    assert cli_main([*argv, "--seeds", "3", "--train-steps", "3000"]) == 0
    (given,) = presets
    assert given.sweep_seed_list == (3,) and given.sweep_steps == given.sweep_tl_steps == 3000
    assert given.transfer_train_steps == 3000
    assert cli_main([*argv, "--train-steps", "3000", "--transfer-train-steps", "500"]) == 0
    assert presets[-1].transfer_train_steps == 500 and presets[-1].train_steps == 3000
    assert cli_main(argv) == 0  # nothing given: the preset's own
    assert presets[-1] == PRESETS["paper"]


def test_algorithms_pick_the_transfer_schemes_and_a_name_it_does_not_run_is_refused(
    tmp_path, monkeypatch, capsys
):
    from sb3_d3ql.experiments import transfer

    grid = transfer.build_grid(1, PRESETS["full"], ["d3ql", "tl_hybrid"])
    assert sorted(grid) == ["D3QL", "hybrid-1000", "hybrid-50"]
    assert {s.algorithm for runs in grid.values() for s in runs} == {"d3ql", "tl_hybrid"}
    given = []

    def run(scenario, preset, out, storage, n_jobs, progress, report_only, algorithms):
        given.append((scenario, algorithms))
        return {"records": {}, "pending": [], "files": []}

    # Both commands hand the algorithms down to each scenario's grid.
    monkeypatch.setattr(transfer, "run_scenario", run)
    argv = ["reproduce", "transfer", "--out", str(tmp_path), "--algorithms"]
    assert cli_main([*argv, "tl_policy"]) == 0
    assert given == [(1, ["tl_policy"]), (2, ["tl_policy"])]
    given.clear()
    assert (
        cli_main(["transfer", "--scenario", "2", "--out", str(tmp_path), "--algorithms", "d3ql"])
        == 0
    )
    assert given == [(2, ["d3ql"])]
    with pytest.raises(SystemExit) as exit_:
        cli_main([*argv, "q_learning"])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert "--algorithms q_learning: transfer runs none of them" in err
    assert "its algorithms: d3ql d3ql_from_start tl_experience tl_hybrid tl_policy" in err
    with pytest.raises(SystemExit) as exit_:
        cli_main(["reproduce", "model", "--out", str(tmp_path), "--algorithms", "d3ql"])
    assert exit_.value.code == 2
    assert "--algorithms does not apply to model" in capsys.readouterr().err


def test_a_sweep_runs_the_transfer_schemes_it_is_asked_for_from_fig_6as_models():
    preset = PRESETS["full"].replace(transfer_train_steps=50_000)
    specs = build_grid("p3", preset, ["optimum", "tl_hybrid", "tl_policy"])
    hybrid = [s for s in specs if s.algorithm == "tl_hybrid"]
    assert len(hybrid) == len(preset.sweeps["p3"]) * len(preset.sweep_seed_list)
    assert {(s.budget, s.source_budget, s.n_experiences) for s in hybrid} == {(50_000, 150_000, 50)}
    assert {s.n_experiences for s in specs if s.algorithm == "tl_policy"} == {0}
    assert not any(s.algorithm == "d3ql" for s in specs)  # only the names asked for
    # The source is the D3QL model on M_S of the same seed that Fig. 6a trains (and shares).
    convergence = {
        s.seed: s.train_key
        for s in build_grid("convergence", preset, ["d3ql"])
        if s.algorithm == "d3ql"
    }
    for spec in hybrid:
        assert runners.transfer_source(spec).train_key == convergence[spec.seed]
        assert spec.config() == sweep_config("p3", spec.value)  # the target: the sweep point
    assert not [s for s in build_grid("p3", preset) if s.algorithm.startswith("tl_")]


@pytest.mark.slow
def test_a_sweeps_hybrid_transfer_learns_the_setting_from_the_m_s_model(tmp_path):
    preset = TINY.replace(sweeps={"p3": (0.2,)}, transfer_train_steps=400, experience_scale=0.02)
    result = run_experiment("p3", preset, tmp_path, ["optimum", "tl_hybrid"], progress=False)
    assert result["pending"] == []
    (record,) = [r for r in result["records"].values() if r["algorithm"] == "tl_hybrid"]
    assert record["training_slots"] >= 400 and record["source_key"].startswith("convergence|M_S")
    summary = (tmp_path / "p3.md").read_text()
    assert "| p3=0.2 | hybrid |" in summary
    # The notes state the budgets of the learners run: hybrid's, and no D3QL-TL.
    assert "hybrid: 400 training slots each" in summary and "D3QL-TL" not in summary
    assert "- preset `tiny`: seeds [0], evaluation" in summary  # no D3QL budget either
