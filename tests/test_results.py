"""The committed results are what their commands write: each Markdown and CSV summary of
``docs/results`` is regenerated from the committed run records and compared byte for byte, and
the README's main-job table is the committed output of ``sb3-d3ql evaluate``."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest

from sb3_d3ql.experiments import reproduce
from sb3_d3ql.experiments.presets import PRESETS

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"


def _table(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.startswith("| ")]


@pytest.mark.slow
@pytest.mark.parametrize(
    "experiment", ["convergence", "policy", "discount", "t_b", "v_r", "p3", "E"]
)
def test_a_summary_is_regenerated_from_the_committed_records(tmp_path, monkeypatch, experiment):
    _assert_regenerated(experiment, "paper", RESULTS, tmp_path, monkeypatch)


def _assert_regenerated(experiment, preset, folder, tmp_path, monkeypatch):
    """``experiment``'s Markdown and CSV outputs, written from the run records in
    ``folder/runs`` with the zoo entries kept in ``folder/zoo_configs`` (their digests are in
    the run keys, not necessarily the shipped ones), are the committed ones."""
    monkeypatch.setenv("SB3_D3QL_ZOO_CONFIGS", str(folder / "zoo_configs"))
    shutil.copytree(folder / "runs", tmp_path / "runs")
    result = reproduce.run_experiment(
        experiment, PRESETS[preset], tmp_path, progress=False, report_only=True
    )
    assert result["pending"] == []
    written = [p for p in result["files"] if p.suffix in (".md", ".csv")]
    assert written
    for path in written:
        assert path.read_text() == (folder / path.name).read_text(), path.name


FULL = RESULTS / "full"


@pytest.mark.slow
@pytest.mark.parametrize("scenario", [1, 2])
@pytest.mark.parametrize(("preset", "folder"), [("paper", RESULTS), ("full", FULL)])
def test_a_transfer_summary_is_regenerated_from_the_committed_records(
    tmp_path, monkeypatch, scenario, preset, folder
):
    from sb3_d3ql.experiments import transfer

    if not (folder / f"transfer{scenario}.md").is_file():
        pytest.skip(f"the {preset} preset's transfer{scenario} has not been written")
    monkeypatch.setenv("SB3_D3QL_ZOO_CONFIGS", str(folder / "zoo_configs"))
    shutil.copytree(folder / "runs", tmp_path / "runs")
    result = transfer.run_scenario(
        scenario, PRESETS[preset], tmp_path, progress=False, report_only=True
    )
    written = [p for p in result["files"] if p.suffix in (".md", ".csv")]
    assert len(written) == 3
    for path in written:
        assert path.read_text() == (folder / path.name).read_text(), path.name


@pytest.mark.slow
@pytest.mark.parametrize(
    "experiment", [p.stem for p in sorted(FULL.glob("*.md")) if p.stem in reproduce.EXPERIMENTS]
)
def test_a_full_preset_summary_is_regenerated_from_its_records(tmp_path, monkeypatch, experiment):
    # The equal-conditions evaluation (preset "full") keeps the zoo entries of its runs beside
    # them; each finished experiment's outputs are what its committed records give.
    _assert_regenerated(experiment, "full", FULL, tmp_path, monkeypatch)


SWEEPS = ("t_b", "v_r", "p3", "E")
#: How the kept sets' outputs were made: (budgets changed from the preset, --algorithms).
#: A sweep of D3QL beside the fixed speeds and the optima, at the preset's budgets.
D3QL_SWEEP: tuple[dict[str, Any], list[str]] = (
    {},
    ["lowest", "middle", "highest", "optimum", "optimum_nora", "d3ql"],
)
#: The same with D3QL-TL (hybrid-50 from the M_S model of the same seed, 5e4 target slots).
HYBRID_SWEEP: tuple[dict[str, Any], list[str]] = (
    {"transfer_train_steps": 50_000},
    [*D3QL_SWEEP[1], "tl_hybrid"],
)
#: D3QL and D3QL-TL on both targets of Fig. 11, at the preset's budgets.
TRANSFER: tuple[dict[str, Any], list[str]] = ({}, ["d3ql", "tl_hybrid"])

FULL_RBF = RESULTS / "full_rbf"
#: The ``full``-preset outputs of the shipped entry without zone ends and snapshot selection
#: in ``docs/results/full_rbf`` and the commands of RESULTS.md that write them.
FULL_RBF_COMMANDS = {
    "t_b": HYBRID_SWEEP,
    "v_r": HYBRID_SWEEP,
    "p3": HYBRID_SWEEP,
    "E": D3QL_SWEEP,
    "transfer": TRANSFER,
}


FULL_SNAPSHOT = RESULTS / "full_snapshot"
#: The ``full``-preset outputs of the shipped entry without zone ends (with snapshot
#: selection) in ``docs/results/full_snapshot`` and the commands of RESULTS.md that write them.
FULL_SNAPSHOT_COMMANDS = {"p3": D3QL_SWEEP, "v_r": D3QL_SWEEP}
FULL_ZONE_ENDS = RESULTS / "full_zone_ends"
#: The shipped entry's ``full``-preset outputs in ``docs/results/full_zone_ends`` and the
#: commands of RESULTS.md that write them.
FULL_ZONE_ENDS_COMMANDS = {
    "p3": HYBRID_SWEEP,
    "v_r": HYBRID_SWEEP,
    "t_b": HYBRID_SWEEP,
    "E": D3QL_SWEEP,
    "transfer": TRANSFER,
}
#: Each set of the shipped entries' outputs: its folder and its commands.
SHIPPED_SETS = {
    "full_rbf": (FULL_RBF, FULL_RBF_COMMANDS),
    "full_snapshot": (FULL_SNAPSHOT, FULL_SNAPSHOT_COMMANDS),
    "full_zone_ends": (FULL_ZONE_ENDS, FULL_ZONE_ENDS_COMMANDS),
}


def _command(name: str, experiment: str) -> str:
    overrides, algorithms = SHIPPED_SETS[name][1][experiment]
    flags = "".join(f" --{k.replace('_', '-')} {v}" for k, v in overrides.items())
    return (
        f"sb3-d3ql reproduce {experiment} --preset full --algorithms {' '.join(algorithms)}"
        f"{flags} --out docs/results/{name}"
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "experiment"),
    [(name, e) for name, (_, commands) in SHIPPED_SETS.items() for e in sorted(commands)],
)
def test_the_shipped_entries_full_preset_outputs_are_regenerated_from_their_records(
    tmp_path, monkeypatch, name, experiment
):
    folder, commands = SHIPPED_SETS[name]
    overrides, algorithms = commands[experiment]
    text = " ".join((ROOT / "docs" / "RESULTS.md").read_text().split())
    assert _command(name, experiment) in text, "RESULTS.md states the command of these outputs"
    monkeypatch.setenv("SB3_D3QL_ZOO_CONFIGS", str(folder / "zoo_configs"))
    shutil.copytree(folder / "runs", tmp_path / "runs")
    preset = PRESETS["full"].replace(**overrides)
    result = reproduce.run_experiment(
        experiment, preset, tmp_path, algorithms, progress=False, report_only=True
    )
    assert result["pending"] == []
    written = [p for p in result["files"] if p.suffix in (".md", ".csv")]
    assert len(written) == (6 if experiment == "transfer" else 2)
    for path in written:
        assert path.read_text() == (folder / path.name).read_text(), path.name


@pytest.mark.parametrize(
    ("folder", "name", "section"),
    [
        *((FULL_RBF, sweep, "## Per setting: seeds, slots and training time") for sweep in SWEEPS),
        *((FULL_RBF, f"transfer{k}", "## The final models, each scored over") for k in (1, 2)),
        *(
            (FULL_SNAPSHOT, sweep, "## Per setting: seeds, slots and training time")
            for sweep in SWEEPS
            if sweep in FULL_SNAPSHOT_COMMANDS
        ),
        *(
            (FULL_ZONE_ENDS, sweep, "## Per setting: seeds, slots and training time")
            for sweep in SWEEPS
            if sweep in FULL_ZONE_ENDS_COMMANDS
        ),
        *(
            (FULL_ZONE_ENDS, f"transfer{k}", "## The final models, each scored over")
            for k in (1, 2)
            if (FULL_ZONE_ENDS / f"transfer{k}.md").is_file()
        ),
    ],
)
def test_the_write_ups_tables_of_the_shipped_entries_are_their_full_preset_output(
    folder, name, section
):
    part = (folder / f"{name}.md").read_text().split(section, 1)[1].split("\n## ", 1)[0]
    rows = _table(part)
    assert len(rows) >= 2  # the header and a learner
    # The table's rows and its count line ("Median >= 0.95 and every seed >= 0.9: ...").
    rows += [line for line in part.splitlines() if line.startswith("Median >= ")]
    text = (ROOT / "docs" / "RESULTS.md").read_text()
    missing = [row for row in rows if row not in text]
    assert not missing, missing


@pytest.mark.parametrize(
    ("experiment", "section"),
    [
        ("ablation", "## Against D3QL, seed by seed"),
        ("convergence", "## Against D3QL-TL, seed by seed"),
        ("convergence", "## Against D3QL, seed by seed"),
        ("convergence", "## Against D3QL-TL along the curves, seed by seed"),
        ("convergence", "## D3QL-TL along its curve against its last evaluation"),
        *(
            (sweep, section)
            for sweep in ("t_b", "v_r", "p3", "E")
            for section in (
                "## Per setting: seeds, slots and training time",
                "## D3QL-TL against D3QL, seed by seed",
                "## From the first setting to the last, seed by seed",
                "## Throughput from the first setting to the last, seed by seed",
            )
        ),
    ],
)
def test_the_write_ups_tables_are_the_full_presets_output(experiment, section):
    summary = FULL / f"{experiment}.md"
    if not summary.is_file():
        pytest.skip(f"the full preset's {experiment} has not been written")
    rows = _table(summary.read_text().split(section, 1)[1].split("\n## ", 1)[0])
    assert len(rows) >= 3
    text = (ROOT / "docs" / "RESULTS.md").read_text()
    missing = [row for row in rows if row not in text]
    assert not missing, missing


def test_the_cartpole_table_in_the_docs_is_its_committed_output():
    committed = _table((RESULTS / "benchmarks" / "cartpole.md").read_text())
    assert len(committed) == 3  # the header, DQN and D3QL
    for doc in (ROOT / "docs" / "d3ql.md",):
        assert all(row in doc.read_text() for row in committed), doc.name


def test_the_readmes_main_job_table_is_the_committed_output():
    readme = _table((ROOT / "README.md").read_text())
    evaluate = _table((RESULTS / "evaluate.md").read_text())
    assert evaluate and all(row in readme for row in evaluate)


def test_the_readmes_baselines_table_is_the_command_beside_it(capsys):
    from sb3_d3ql import cli

    committed = (RESULTS / "baselines.md").read_text()
    assert cli.main(["baselines", "--n-slots", "100000", "--seed", "0"]) == 0
    assert capsys.readouterr().out == committed
    rows = _table(committed)
    assert len(rows) == 4 and all(row in (ROOT / "README.md").read_text() for row in rows)


def _benchmark(name: str):
    """A module of ``benchmarks/`` (not a package) by file name."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_discount_horizon_table_is_its_csv():
    import csv

    module = _benchmark("discount_horizon")
    with open(RESULTS / "discount_horizon.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    expected = module.HEADER + module.table(rows) + "\n"
    assert (RESULTS / "discount_horizon.md").read_text() == expected


@pytest.mark.parametrize("zone_ends", [False, True])
def test_the_decision_ceiling_table_is_its_csv(zone_ends):
    import csv

    module = _benchmark("decision_ceiling")
    stem = module.stem(zone_ends)
    with open(RESULTS / f"{stem}.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    expected = module.header(zone_ends) + module.table(rows) + "\n"
    assert (RESULTS / f"{stem}.md").read_text() == expected


@pytest.mark.parametrize(
    ("name", "n_commands", "also_in_results"), [("robust", 2, False), ("offgrid", 1, True)]
)
def test_the_screen_tables_in_the_write_up_are_its_csv(name, n_commands, also_in_results):
    """Each summary and per-seed table of ``screens/<name>.md`` is what ``screen.py
    --summary-only [--per-seed] --csv docs/results/screens/<name>.csv`` prints from the
    committed CSV for the command beside it (and, for the off-grid settings, RESULTS.md prints
    the summary too)."""
    import re

    module = _benchmark("screen")
    text = (RESULTS / "screens" / f"{name}.md").read_text()
    rows = module.read_rows(RESULTS / "screens" / f"{name}.csv")
    commands = re.findall(r"`python benchmarks/screen\.py --summary-only([^`]*)`", text)
    assert len(commands) >= n_commands
    for command in commands:
        words = command.split()
        groups: dict[str, list[str]] = {}
        flag = None
        for word in words:
            if word.startswith("--"):
                flag = word[2:]
                groups.setdefault(flag, [])
            else:
                groups[flag].append(word)
        # (screen.py's --csv is robust.csv by default)
        assert groups.get("csv", ["docs/results/screens/robust.csv"]) == [
            f"docs/results/screens/{name}.csv"
        ], command
        options, settings, seeds = groups["options"], groups["settings"], groups["seeds"]
        table = module.summary(rows, options, settings, seeds)
        assert table in text, f"stale summary for {command}"
        if also_in_results:
            assert table in (ROOT / "docs" / "RESULTS.md").read_text(), command
        if "per-seed" in groups:
            assert module.per_seed(rows, options, settings, seeds) in text, command
        if "paired" in groups:
            assert module.paired(rows, options, settings, seeds) in text, command


def test_the_write_ups_screen_medians_are_its_csv():
    """The entry rows of RESULTS.md's robust-learner table: each "median (worst)" cell is the
    screen's summary over the screen's or the validation's settings and seeds."""
    import re

    module = _benchmark("screen")
    rows = module.read_rows(RESULTS / "screens" / "robust.csv")
    text = (ROOT / "docs" / "RESULTS.md").read_text()
    section = text.split("## One entry for every setting", 1)[1].split("\n## ", 1)[0]
    groups = {
        "screen": (["M_S", "M_T2", "t_b=40", "p3=0.1", "v_r=4", "E=800"], [0, 1]),
        "validation": (["t_b=30", "p3=0.25", "v_r=3", "E=200", "E=550", "M_T1", "M_S"], [4, 5]),
    }
    checked = 0
    for line in section.splitlines():
        found = re.match(r"\| .*\(`(\w+)`\) \| ([\d.]+ \([\d.]+\)) \| ([\d.]+ \([\d.]+\)) \|", line)
        if not found:
            continue
        option, *cells = found.groups()
        for cell, (settings, seeds) in zip(cells, groups.values(), strict=True):
            last = module.summary(rows, [option], settings, seeds).splitlines()[-1]
            assert f"| {cell} |" in last, (option, cell, last)
            checked += 1
    assert checked >= 4


def test_the_solver_docs_figures_are_its_benchmark_output():
    # docs/solver.md's "Figures on M_S": every number of its tables and of its behaviour lines
    # is printed by `python benchmarks/solver.py` in solver.txt (digit groups "98 250" joined).
    import re

    output = (RESULTS / "benchmarks" / "solver.txt").read_text()
    doc = (ROOT / "docs" / "solver.md").read_text()
    section = doc.split("## Figures on `M_S`", 1)[1].split("\n## ", 1)[0]
    lines = [
        line
        for line in section.splitlines()
        if line.startswith("|") or "took" in line or "voluntary" in line or "forced back" in line
    ]
    assert len(lines) >= 20
    number = r"-?\d+(?:\.\d+)?"
    printed = set(re.findall(number, output))
    text = re.sub(r"(\d) (\d{3})\b", r"\1\2", "\n".join(lines).replace("`M_S`", ""))
    missing = [n for n in re.findall(number, text) if n not in printed]
    assert not missing, missing


def test_the_fixed_speed_gains_are_what_the_benchmark_computes(monkeypatch):
    import csv

    bench = _benchmark("fixed_speed_gains")
    committed = list(csv.DictReader((RESULTS / "fixed_speed_gains.csv").open()))
    assert len(committed) == 3 * 40
    monkeypatch.setattr(bench, "PAPER_SWEEPS", {"t_b": (5, 50), "p3": (1.0,)})
    computed = bench.rows(["t_b", "p3"])
    chosen = [r for r in committed if r["setting"] in ("t_b=5", "t_b=50", "p3=1")]
    assert [{k: str(v) for k, v in r.items()} for r in computed] == chosen
    table = (RESULTS / "fixed_speed_gains.md").read_text()
    assert bench.table(committed) in table


@pytest.mark.parametrize(
    ("heading", "sources"),
    [
        ("## Fig. 7: battery replacement time", [FULL / "t_b.md"]),
        ("## Fig. 8: return speed", [FULL / "v_r.md"]),
        ("## Fig. 9: packet probability", [FULL / "p3.md"]),
        ("## Fig. 10: energy capacity", [FULL / "E.md"]),
    ],
)
def test_every_four_digit_figure_of_a_full_sweep_section_is_printed(heading, sources):
    # Rewards, gains and differences to 4 digits: each is in the sweep's summary, in the exact
    # fixed-speed gains or a parameter of docs/model.md.
    import re

    text = (ROOT / "docs" / "RESULTS.md").read_text()
    section = text.split(heading, 1)[1].split("\n## ", 1)[0]
    quoted = set(re.findall(r"\d\.\d{4}\b", section))
    assert len(quoted) >= 30
    extra = [RESULTS / "fixed_speed_gains.md", ROOT / "docs" / "model.md"]
    printed = "".join(path.read_text() for path in [*sources, *extra])
    missing = sorted(q for q in quoted if q not in printed)
    assert not missing, missing


def test_every_figure_of_the_full_transfer_section_is_printed():
    # Ratios and rewards (3-4 decimals) and slot counts: each is in a scenario's summary or the
    # decision ceiling it cites.
    import re

    text = (ROOT / "docs" / "RESULTS.md").read_text()
    section = text.split("## Fig. 11: transfer learning", 1)[1].split("\n## ", 1)[0]
    decimals = set(re.findall(r"(?<![\d.])\d\.\d{3,4}\b", section))
    slots = set(re.findall(r"(?<![\d.,\[+-])\d{5,6}\b", section))
    assert len(decimals) >= 100 and len(slots) >= 20
    sources = [FULL / "transfer1.md", FULL / "transfer2.md", RESULTS / "decision_ceiling.md"]
    printed = "".join(path.read_text() for path in sources)
    missing = sorted(q for q in decimals | slots if q not in printed)
    assert not missing, missing


def test_the_readmes_benchmark_figures_are_their_committed_outputs():
    # Each Benchmarks row that writes docs/results/benchmarks/NAME.txt quotes only numbers
    # that file holds (as printed, thousands separators included).
    import re

    rows = [
        line
        for line in (ROOT / "README.md").read_text().splitlines()
        if re.match(r"\| `python benchmarks/\w+\.py[^`]* > docs/results/benchmarks/\w+\.txt`", line)
    ]
    assert len(rows) >= 3
    for row in rows:
        name = re.search(r"> docs/results/benchmarks/(\w+\.txt)`", row).group(1)
        output = (RESULTS / "benchmarks" / name).read_text()
        description = row.split("|")[2]
        number = r"(?<![\w.])\d[\d,]*(?:\.\d+)?"
        printed = set(re.findall(number, output))
        # Whole numbers: 1.5 is not a match for a printed 1.55.
        missing = [
            n for n in re.findall(number, description.replace("E = ", "")) if n not in printed
        ]
        assert not missing, (name, missing)


def test_the_throughput_table_in_the_docs_is_its_committed_output():
    committed = _table((RESULTS / "benchmarks" / "throughput.txt").read_text())
    assert len(committed) == 3  # the header and one row per train_freq
    text = (ROOT / "docs" / "d3ql.md").read_text()
    assert all(row in text for row in committed)


@pytest.mark.parametrize(
    ("heading", "sources"),
    [
        ("## Fig. 6a: convergence", [FULL / "convergence.md"]),
        ("## Fig. 7: battery replacement time", [FULL / "t_b.md"]),
        ("## Fig. 8: return speed", [FULL / "v_r.md"]),
        ("## Fig. 9: packet probability", [FULL / "p3.md"]),
        ("## Fig. 10: energy capacity", [FULL / "E.md"]),
        (
            "## Fig. 11 with the `paper`-run entry",
            [RESULTS / "transfer1.md", RESULTS / "transfer2.md"],
        ),
        ("## Fig. 11: transfer learning", [FULL / "transfer1.md", FULL / "transfer2.md"]),
    ],
)
def test_every_interval_a_section_quotes_is_in_its_summaries(heading, sources):
    # "+0.304 [+0.240, +0.368]" (or to 4 digits, or whole slots "-33007 [-48590, -17423]"):
    # each signed interval of the write-up's section is printed in one of the summaries it is
    # judged on.
    import re

    text = (ROOT / "docs" / "RESULTS.md").read_text()
    section = text.split(heading, 1)[1].split("\n## ", 1)[0]
    number = r"[-+]\d+(?:\.\d{3,4})?"
    quoted = re.findall(rf"{number} \[{number}, {number}\]", section)
    assert len(quoted) >= 5
    printed = "".join(path.read_text() for path in sources)
    missing = [q for q in quoted if q not in printed]
    assert not missing, missing


def test_the_readmes_ci_timing_is_the_committed_dry_run():
    import re

    record = (RESULTS / "benchmarks" / "ci.txt").read_text()
    minutes, seconds = re.search(r"^real\s+(\d+)m([\d.]+)s$", record, re.M).groups()
    total = round(int(minutes) * 60 + float(seconds))
    tests = round(float(re.search(r" in ([\d.]+)s ", record).group(1)))
    readme = " ".join((ROOT / "README.md").read_text().split())
    said = (
        f"took {total // 60} min {total % 60} s in all, the tests {tests // 60} min {tests % 60} s"
    )
    assert said in readme


@pytest.mark.parametrize(
    ("learner_set", "sweep"),
    [
        (folder, s)
        for folder in (FULL_SNAPSHOT, FULL_ZONE_ENDS)
        for s in SWEEPS
        if (folder / f"{s}_paired.md").exists()
    ],
    ids=lambda value: getattr(value, "name", value),
)
def test_the_paired_sets_tables_are_the_command_beside_them(learner_set, sweep):
    import re

    committed = (learner_set / f"{sweep}_paired.md").read_text()
    # The header names both sets: "d3ql (<learner set>) median | d3ql (<baseline set>) median".
    named = re.findall(r"\| d3ql \((\w+)\) median", committed.splitlines()[0])
    assert len(named) == 2 and named[0] == learner_set.name, committed.splitlines()[0]
    baseline_set = RESULTS / named[1]
    assert _benchmark("paired_sets").paired(sweep, learner_set, baseline_set) == committed
    text = " ".join((ROOT / "docs" / "RESULTS.md").read_text().split())
    assert (
        f"python benchmarks/paired_sets.py --sweep {sweep} --learner-set "
        f"docs/results/{learner_set.name} --baseline-set docs/results/{baseline_set.name}" in text
    )
    rows = _table(committed)
    assert rows and all(row in (ROOT / "docs" / "RESULTS.md").read_text() for row in rows)
