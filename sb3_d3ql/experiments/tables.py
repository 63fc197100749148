"""The tables of the evaluation: one row per run (CSV) and the Markdown summary per setting."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

from sb3_d3ql.common.files import atomic_write_text
from sb3_d3ql.experiments import plots

#: Columns of the per-run CSV files, in order.
COLUMNS = (
    "experiment", "setting", "scenario", "sweep", "value", "algorithm", "n_experiences", "seed",
    "average_reward", "throughput", "energy_per_slot", "voluntary_returns", "forced_returns",
    "mean_energy_at_return", "exact_gain", "budget", "training_slots", "eval_slots",
    "train_seconds", "wall_time_s", "key",
)  # fmt: skip


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (:func:`~sb3_d3ql.common.files.atomic_write_text`)."""
    atomic_write_text(path, text)


def runs_table(records: Sequence[dict[str, Any]]) -> pd.DataFrame:
    """One row per run with :data:`COLUMNS` (missing metrics are empty)."""
    frame = pd.DataFrame([{c: r.get(c) for c in COLUMNS} for r in records], columns=COLUMNS)
    return frame.sort_values(["sweep", "value", "algorithm", "seed"], na_position="first",
                             kind="stable").reset_index(drop=True)  # fmt: skip


def summary_table(runs: pd.DataFrame) -> str:
    """Markdown table: mean (min-max over seeds) of each metric per setting and algorithm;
    ``exact gain`` is the solver's exact average reward per slot of the policy (solver rows)."""
    lines = [
        "| setting | algorithm | runs | avg reward/slot | throughput (pkt/slot) | "
        "energy (units/slot) | returns (vol./forced) | budget (slots) | exact gain |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    runs = runs.copy()
    runs["_order"] = runs["value"].fillna(-1.0)
    for (_, setting, algorithm), g in runs.groupby(["_order", "setting", "algorithm"], sort=True):

        def cell(metric: str, g: pd.DataFrame = g) -> str:
            values = g[metric].astype(float)
            if len(values) == 1:
                return f"{values.iloc[0]:.4f}"
            return f"{values.mean():.4f} ({values.min():.3f}..{values.max():.3f})"

        gains = g["exact_gain"].dropna().astype(float)
        gain = f"{gains.mean():.4f}" if len(gains) else ""
        lines.append(
            f"| {setting} | {plots.label(algorithm)} | {len(g)} | {cell('average_reward')} | "
            f"{cell('throughput')} | {cell('energy_per_slot')} | "
            f"{g['voluntary_returns'].mean():.0f}/{g['forced_returns'].mean():.0f} | "
            f"{int(g['budget'].max())} | {gain} |"
        )
    return "\n".join(lines) + "\n"


def save_csv(frame: pd.DataFrame, path: Path) -> None:
    """Write ``frame`` as CSV (no index) to ``path`` atomically."""
    write_text(path, frame.to_csv(index=False))


def policy_table(trace: pd.DataFrame) -> str:
    """Markdown: per traced policy, the speed it flies in each zone (m/slot, the most frequent
    while flying; several: all of them, most frequent first) and its first returns (slot,
    position in m along the loop, energy left, chosen or forced).

    :param trace: rows of :func:`~sb3_d3ql.experiments.runners.policy_trace` with a column
        ``algorithm``.
    """
    zones = sorted(z for z in trace["zone"].unique() if z >= 0)
    lines = [
        "| policy | " + " | ".join(f"speed in zone {z + 1}" for z in zones) + " | returns |",
        "|---|" + "---|" * len(zones) + "---|",
    ]
    for algorithm, g in trace.groupby("algorithm", sort=False):
        flying = g[g["speed"] > 0]
        cells = []
        for z in zones:
            counts = flying.loc[flying["zone"] == z, "speed"].value_counts()
            cells.append(", ".join(str(int(v)) for v in counts.index) or "-")
        returns = g[g["voluntary_return"] | g["forced_return"]].head(3)
        text = "; ".join(
            f"slot {int(r.slot)} at {int(r.position)} m, energy {int(r.energy)}"
            f" ({'chosen' if r.voluntary_return else 'forced'})"
            for r in returns.itertuples()
        )
        lines.append(f"| {plots.label(algorithm)} | " + " | ".join(cells) + f" | {text or '-'} |")
    return "\n".join(lines) + "\n"


#: A learner below this ratio to the exact optimum fails a setting (named in the summaries).
FAIL_RATIO = 0.9
#: A learner learns a setting when its median ratio over the seeds is at least this and every
#: seed at least :data:`FAIL_RATIO` (:func:`setting_table`'s last column).
LEARNED_MEDIAN = 0.95


def ratio_table(runs: pd.DataFrame, learners: Sequence[str]) -> str:
    """Markdown: each learner's ratio to the exact optimum (its average reward per slot over
    the solver's exact gain at the same setting) per setting: median (min..max over seeds), the
    settings whose median is below :data:`FAIL_RATIO` marked, and a list of them.

    :param runs: :func:`runs_table` rows of one experiment, the ``optimum`` rows included.
    """
    optimum = runs[runs["algorithm"] == "optimum"].groupby("setting")["exact_gain"].first()
    present = [a for a in learners if a in set(runs["algorithm"])]
    if optimum.empty or not present:
        return ""
    header = "| setting | exact optimum | " + " | ".join(plots.label(a) for a in present) + " |"
    lines = [header, "|---|---|" + "---|" * len(present)]
    failing: list[str] = []
    order = runs.drop_duplicates("setting").sort_values("value", kind="stable")["setting"]
    for setting in order:
        if setting not in optimum.index:
            continue
        cells = []
        for algorithm in present:
            g = runs[(runs["setting"] == setting) & (runs["algorithm"] == algorithm)]
            ratios = g["average_reward"].astype(float) / float(optimum[setting])
            if ratios.empty:
                cells.append("-")
                continue
            median = float(ratios.median())
            mark = f" **<{FAIL_RATIO:g}**" if median < FAIL_RATIO else ""
            if median < FAIL_RATIO:
                failing.append(f"{plots.label(algorithm)} at {setting} ({median:.3f})")
            cells.append(
                f"{median:.3f} ({ratios.min():.3f}..{ratios.max():.3f}, n={len(ratios)}){mark}"
            )
        lines.append(f"| {setting} | {float(optimum[setting]):.4f} | " + " | ".join(cells) + " |")
    below = "; ".join(failing) if failing else "none"
    lines.append("")
    lines.append(f"Median ratio below {FAIL_RATIO:g}: {below}.")
    return "\n".join(lines) + "\n"


def _setting_groups(
    runs: pd.DataFrame, learners: Sequence[str]
) -> Iterator[tuple[str, str, pd.DataFrame, float]]:
    """``(setting, learner, its rows, the setting's exact gain)`` for every setting with an
    ``optimum`` row, in sweep order (by ``value``), and every learner of ``learners`` that
    ``runs`` holds, in that order (its rows may be empty at a setting)."""
    optimum = runs[runs["algorithm"] == "optimum"].groupby("setting")["exact_gain"].first()
    present = [a for a in learners if a in set(runs["algorithm"])]
    order = runs.drop_duplicates("setting").sort_values("value", kind="stable")["setting"]
    for setting in order:
        if setting in optimum.index:
            for algorithm in present:
                rows = runs[(runs["setting"] == setting) & (runs["algorithm"] == algorithm)]
                yield setting, algorithm, rows, float(optimum[setting])


def setting_table(runs: pd.DataFrame, learners: Sequence[str]) -> str:
    """Markdown: one row per setting and learner with its ratio to the exact optimum over the
    seeds (median, min, how many seeds reach :data:`FAIL_RATIO`), the median training slots
    and training seconds (``train_seconds``; ``-`` where the model was reused) and whether it
    learned the setting (median >= :data:`LEARNED_MEDIAN`, every seed >= :data:`FAIL_RATIO`,
    on the unrounded ratios), then, over more than one setting, per learner the number of
    settings it learned.

    :param runs: :func:`runs_table` rows of one experiment, the ``optimum`` rows included.
    """
    groups = list(_setting_groups(runs, learners))
    if not groups:
        return ""
    lines = [
        f"| setting | learner | seeds | median ratio | min ratio | seeds >= {FAIL_RATIO:g} | "
        "training slots (median) | training seconds (median) | "
        f"median >= {LEARNED_MEDIAN:g}, every seed >= {FAIL_RATIO:g} |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    learned: dict[str, list[bool]] = {}
    for setting, algorithm, g, gain in groups:
        if not g.empty:
            ratios = g["average_reward"].astype(float) / gain
            seconds = pd.to_numeric(g["train_seconds"], errors="coerce").dropna()
            slots = pd.to_numeric(g["training_slots"], errors="coerce").dropna()
            ok = bool(ratios.median() >= LEARNED_MEDIAN and ratios.min() >= FAIL_RATIO)
            learned.setdefault(algorithm, []).append(ok)
            lines.append(
                f"| {setting} | {plots.label(algorithm)} | {len(g)} | {ratios.median():.3f} | "
                f"{ratios.min():.3f} | {int((ratios >= FAIL_RATIO).sum())} | "
                + (f"{slots.median():.0f}" if len(slots) else "-")
                + " | "
                + (f"{seconds.median():.0f}" if len(seconds) else "-")
                + f" | {'yes' if ok else 'no'} |"
            )
    if len({setting for setting, *_ in groups}) > 1:
        counts = "; ".join(
            f"{plots.label(a)} at {sum(oks)} of {len(oks)}" for a, oks in learned.items()
        )
        lines += ["", f"Median >= {LEARNED_MEDIAN:g} and every seed >= {FAIL_RATIO:g}: "
                  f"{counts or 'none'}."]  # fmt: skip
    return "\n".join(lines) + "\n"


def run_table(runs: pd.DataFrame, learners: Sequence[str]) -> str:
    """Markdown: one row per learner run, in sweep order then learner then seed: its ratio to
    the setting's exact optimum, average reward per slot, throughput (packets per slot), energy
    (units per slot), returns by choice and forced, and the mean energy left at a return.

    :param runs: :func:`runs_table` rows of one experiment, the ``optimum`` rows included.
    """
    groups = list(_setting_groups(runs, learners))
    if not groups:
        return ""
    lines = [
        "| setting | learner | seed | ratio | avg reward/slot | throughput (pkt/slot) | "
        "energy (units/slot) | returns (vol./forced) | energy at return |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for setting, algorithm, g, gain in groups:
        for row in g.sort_values("seed", kind="stable").itertuples(index=False):
            reward = float(row.average_reward)
            lines.append(
                f"| {setting} | {plots.label(algorithm)} | {int(row.seed)} | "
                f"{reward / gain:.3f} | {reward:.4f} | "
                f"{float(row.throughput):.4f} | {float(row.energy_per_slot):.4f} | "
                f"{int(row.voluntary_returns)}/{int(row.forced_returns)} | "
                f"{float(row.mean_energy_at_return):.1f} |"
            )
    return "\n".join(lines) + "\n"


def paired_table(runs: pd.DataFrame, reference: str, learners: Sequence[str]) -> str:
    """Markdown: each learner's ratio to the exact optimum over seeds (median, mean with its
    95% interval) and its paired per-seed difference to ``reference`` (learner - reference,
    mean with its 95% interval) with the verdict of the claim "``reference`` is better"
    (:func:`~sb3_d3ql.experiments.verdicts.verdict`).

    :param runs: :func:`runs_table` rows of one setting, the ``optimum`` row included.
    """
    from sb3_d3ql.experiments.verdicts import interval, paired_differences, signed, verdict

    gains = runs[runs["algorithm"] == "optimum"]["exact_gain"].dropna()
    if gains.empty:
        return ""
    gain = float(gains.iloc[0])

    def ratios(algorithm: str) -> dict[int, float]:
        g = runs[runs["algorithm"] == algorithm]
        return {
            int(s): float(r) / gain for s, r in zip(g["seed"], g["average_reward"], strict=True)
        }

    lines = [
        f"| learner | seeds | median ratio | mean ratio [95% interval] | minus "
        f"{plots.label(reference)} [95% interval] | {plots.label(reference)} better |",
        "|---|---|---|---|---|---|",
    ]
    base = ratios(reference)
    for algorithm in [reference, *[a for a in learners if a != reference]]:
        mine = ratios(algorithm)
        if not mine:
            continue
        found = interval(list(mine.values()))
        median = pd.Series(list(mine.values())).median()
        spread = f" [{found.low:.3f}, {found.high:.3f}]" if found.n > 1 else ""
        cells = [f"{median:.3f}", f"{found.mean:.3f}{spread}"]
        if algorithm == reference or not base:
            cells += ["", ""]
        else:
            differences = paired_differences(mine, base)
            paired = interval(differences)
            claim = verdict([-d for d in differences], "greater")
            cells += [signed(paired), claim]
        lines.append(f"| {plots.label(algorithm)} | {len(mine)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def sweep_paired_table(runs: pd.DataFrame, learner: str, baseline: str) -> str:
    """Markdown: per setting of a sweep, the paired per-seed difference of the ratio to the
    exact optimum, ``learner - baseline`` (mean with its 95% interval), and the verdict of the
    claim "``learner`` is better" (:func:`~sb3_d3ql.experiments.verdicts.verdict`), then a count
    of the verdicts.

    :param runs: :func:`runs_table` rows of one sweep, the ``optimum`` rows included.
    """
    from sb3_d3ql.experiments.verdicts import (
        VERDICTS,
        interval,
        paired_differences,
        signed,
        verdict,
    )

    optimum = runs[runs["algorithm"] == "optimum"].groupby("setting")["exact_gain"].first()
    if optimum.empty or not {learner, baseline} <= set(runs["algorithm"]):
        return ""
    name, other = plots.label(learner), plots.label(baseline)
    lines = [
        f"| setting | seeds | {name} median | {other} median | {name} minus {other} "
        f"[95% interval] | {name} better |",
        "|---|---|---|---|---|---|",
    ]
    counts = dict.fromkeys(VERDICTS, 0)
    order = runs.drop_duplicates("setting").sort_values("value", kind="stable")["setting"]
    for setting in order:
        if setting not in optimum.index:
            continue
        at = runs[runs["setting"] == setting]
        gain = float(optimum[setting])
        mine, base = (
            {
                int(seed): float(reward) / gain
                for seed, reward in zip(g["seed"], g["average_reward"], strict=True)
            }
            for g in (at[at["algorithm"] == a] for a in (learner, baseline))
        )
        if not mine or not base or not set(mine) & set(base):
            continue
        differences = paired_differences(mine, base)
        paired = interval(differences)
        claim = verdict(differences, "greater")
        counts[claim] += 1
        median = pd.Series(list(mine.values())).median()
        other_median = pd.Series(list(base.values())).median()
        lines.append(
            f"| {setting} | {paired.n} | {median:.3f} | {other_median:.3f} | {signed(paired)} "
            f"| {claim} |"
        )
    lines.append("")
    lines.append(
        f'Claim "{name} is better than {other}": '
        + ", ".join(f"{v} at {n}" for v, n in counts.items())
        + f" of {sum(counts.values())} settings."
    )
    return "\n".join(lines) + "\n"


def curve_paired_table(
    curves: pd.DataFrame,
    gain: float,
    reference: str,
    learners: Sequence[str],
    slots: Sequence[int],
) -> str:
    """Markdown: along the learning curves, each learner's ratio to the exact optimum and its
    paired per-seed difference to ``reference`` (learner - reference, mean with its 95%
    interval) with the verdict of the claim "``reference`` is better"
    (:func:`~sb3_d3ql.experiments.verdicts.verdict`), at the evaluation nearest each of
    ``slots`` (training slots).

    :param curves: one row per evaluation: ``algorithm``, ``seed``, ``point`` (its index along
        the curve), ``slots`` (training slots), ``average_reward`` (per slot).
    :param gain: the exact optimum's reward per slot (the ratio's denominator).
    """
    from sb3_d3ql.experiments.verdicts import interval, paired_differences, signed, verdict

    present = [a for a in learners if a != reference and a in set(curves["algorithm"])]
    if reference not in set(curves["algorithm"]) or not present:
        return ""
    at_point = curves.groupby("point")["slots"].median()

    def ratios(algorithm: str, point: int) -> dict[int, float]:
        g = curves[(curves["algorithm"] == algorithm) & (curves["point"] == point)]
        return {
            int(s): float(r) / gain for s, r in zip(g["seed"], g["average_reward"], strict=True)
        }

    name = plots.label(reference)
    lines = [
        f"| training slots | learner | mean ratio | {name} mean ratio | minus {name} "
        f"[95% interval] | {name} better |",
        "|---|---|---|---|---|---|",
    ]
    points = dict.fromkeys(int((at_point - mark).abs().idxmin()) for mark in slots)
    for point in points:
        base = ratios(reference, point)
        for algorithm in present:
            mine = ratios(algorithm, point)
            if not mine or not set(mine) & set(base):
                continue
            differences = paired_differences(mine, base)
            paired = interval(differences)
            mean = sum(mine.values()) / len(mine)
            base_mean = sum(base.values()) / len(base)
            claim = verdict([-d for d in differences], "greater")
            spread = signed(paired, 3)
            lines.append(
                f"| {int(at_point[point])} | {plots.label(algorithm)} | {mean:.3f} | "
                f"{base_mean:.3f} | {spread} | {claim} |"
            )
    return "\n".join(lines) + "\n"


def curve_to_end_table(
    curves: pd.DataFrame, gain: float, algorithm: str, slots: Sequence[int]
) -> str:
    """Markdown: one learner's ratio to the exact optimum along its learning curve against its
    last evaluation, paired by seed (evaluation - last, mean with its 95% interval), with the
    verdict of the claim "it has converged by then": ``"does not reproduce"`` when the
    interval is below 0 (:func:`~sb3_d3ql.experiments.verdicts.verdict` of "below the last"
    holds), else ``"inconclusive"`` (a paired interval cannot show that two values are equal).

    :param curves: as in :func:`curve_paired_table`; the evaluations are labelled by their
        median training slots over every learner of ``curves``, as there.
    """
    from sb3_d3ql.experiments.verdicts import interval, paired_differences, signed, verdict

    g = curves[curves["algorithm"] == algorithm]
    if g.empty:
        return ""
    at_point = curves.groupby("point")["slots"].median()
    last = int(g["point"].max())

    def ratios(point: int) -> dict[int, float]:
        h = g[g["point"] == point]
        return {
            int(s): float(r) / gain for s, r in zip(h["seed"], h["average_reward"], strict=True)
        }

    end = ratios(last)
    rows = []
    for point in dict.fromkeys(int((at_point - mark).abs().idxmin()) for mark in slots):
        mine = ratios(point)
        if point == last or not set(mine) & set(end):
            continue
        differences = paired_differences(mine, end)
        paired = interval(differences)
        spread = signed(paired, 3)
        below = verdict(differences, "less") == "holds"
        rows.append(
            f"| {int(at_point[point])} | {sum(mine.values()) / len(mine):.3f} | "
            f"{sum(end.values()) / len(end):.3f} | {spread} | "
            f"{'does not reproduce' if below else 'inconclusive'} |"
        )
    if not rows:
        return ""
    header = [
        "| training slots | mean ratio | at the last evaluation | minus the last [95% interval] "
        "| converged by then |",
        "|---|---|---|---|---|",
    ]
    return "\n".join(header + rows) + "\n"


def trend_table(
    runs: pd.DataFrame, algorithms: Sequence[str], metric: str = "average_reward"
) -> str:
    """Markdown: each policy's ``metric`` at the last setting of a sweep minus at the first,
    paired by seed (mean with its 95% interval; one run: the difference itself), the evidence
    for a claim that the metric rises or falls along the sweep
    (:func:`~sb3_d3ql.experiments.verdicts.verdict`: it holds when the interval excludes 0 in
    the claimed direction).

    :param runs: :func:`runs_table` rows of one sweep.
    :param metric: a column of ``runs``: ``"average_reward"`` (per slot) or ``"throughput"``
        (packets per slot).
    """
    from sb3_d3ql.experiments.verdicts import interval, paired_differences, signed

    order = runs.drop_duplicates("setting").sort_values("value", kind="stable")["setting"]
    if len(order) < 2:
        return ""
    first, last = str(order.iloc[0]), str(order.iloc[-1])
    lines = [
        f"| policy | runs | at {first} | at {last} | {last} minus {first} [95% interval] |",
        "|---|---|---|---|---|",
    ]
    for algorithm in algorithms:
        g = runs[runs["algorithm"] == algorithm]
        ends = [
            {int(s): float(r) for s, r in zip(h["seed"], h[metric], strict=True) if pd.notna(r)}
            for h in (g[g["setting"] == first], g[g["setting"] == last])
        ]
        if not ends[0] or not ends[1] or not set(ends[0]) & set(ends[1]):
            continue
        found = interval(paired_differences(ends[1], ends[0]))
        spread = signed(found, 4)
        lines.append(
            f"| {plots.label(algorithm)} | {found.n} | "
            f"{sum(ends[0].values()) / len(ends[0]):.4f} | "
            f"{sum(ends[1].values()) / len(ends[1]):.4f} | {spread} |"
        )
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""
