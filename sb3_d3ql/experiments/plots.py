"""The paper's figures (Section V) from the result tables, with matplotlib's Agg backend.

Every function takes the tables written by :mod:`sb3_d3ql.experiments.reproduce` (pandas
DataFrames, one row per run or per curve point) and writes one PNG per paper figure, with
labelled axes and units. Files are written atomically (temporary file, then rename).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from sb3_d3ql.common.files import atomic_write_bytes
from sb3_d3ql.experiments.presets import SWEEP_AXES
from sb3_d3ql.experiments.runners import get_algorithm
from sb3_d3ql.experiments.verdicts import t_quantile

#: Line style per algorithm: (colour, marker, linestyle).
STYLES: dict[str, tuple[str, str, str]] = {
    "lowest": ("tab:gray", "v", ":"),
    "middle": ("tab:brown", "s", ":"),
    "highest": ("tab:pink", "^", ":"),
    "q_learning": ("tab:green", "o", "-"),
    "d3ql": ("tab:blue", "D", "-"),
    "d3ql_nora": ("tab:purple", "x", "-"),
    "d3ql_tl": ("tab:red", "*", "-"),
    "dqn": ("tab:orange", "h", "-"),
    "optimum": ("black", "", "--"),
    "optimum_nora": ("tab:cyan", "", "--"),
    "optimum_discounted": ("tab:olive", "P", "-."),
}
METRICS = {
    "average_reward": "average reward (per slot)",
    "throughput": "throughput (packets/slot)",
    "energy_per_slot": "energy consumption (units/slot)",
}
ZONE_COLOURS = ("0.55", "0.75", "0.4", "0.85")
SPEED_COLOURS = {0: "tab:gray", 1: "tab:green", 3: "tab:orange", 5: "tab:red"}


def label(algorithm: str) -> str:
    """Legend label of an algorithm."""
    try:
        return get_algorithm(algorithm).label
    except ValueError:
        return algorithm


def save(fig: plt.Figure, path: Path) -> Path:
    """Save ``fig`` to ``path`` atomically (in the format of its suffix) and close it."""
    path = Path(path)
    image = io.BytesIO()
    try:
        fig.savefig(image, format=path.suffix[1:] or None, dpi=120, bbox_inches="tight")
    finally:
        plt.close(fig)
    atomic_write_bytes(path, image.getvalue())
    return path


def plot_convergence(
    curves: pd.DataFrame,
    runs: pd.DataFrame,
    path: Path,
    title: str = "Fig. 6a: convergence on $M_S$",
) -> Path:
    """Fig. 6a: average reward vs training slots, mean and 95% confidence band over seeds
    (Student t), with the exact optimum, the exact NoRA optimum and the best fixed speed as
    horizontal lines.

    :param curves: columns ``algorithm, seed, point, slots, average_reward`` (``point``: index
        of the evaluation along the curve; a point's slots are averaged over the seeds).
    :param runs: one row per run (``algorithm, average_reward``) for the reference lines.
    """
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for index, (algorithm, group) in enumerate(curves.groupby("algorithm", sort=False)):
        # Fig. 11's schemes have no style of their own: one colour each from the cycle.
        colour, marker, _ = STYLES.get(algorithm, (f"C{index % 10}", "o", "-"))
        by_point = group.groupby("point")
        slots = by_point["slots"].mean()
        reward = by_point["average_reward"].agg(["mean", "std", "count"])
        n = int(reward["count"].max())
        ax.plot(
            slots,
            reward["mean"],
            color=colour,
            marker=marker,
            markersize=4,
            label=f"{label(algorithm)} (n={n})",
        )
        if n > 1:
            half = t_quantile(reward["count"] - 1) * reward["std"] / np.sqrt(reward["count"])
            low, high = reward["mean"] - half, reward["mean"] + half
            ax.fill_between(slots, low, high, color=colour, alpha=0.15)
    _reference_lines(ax, runs)
    # The y range of the mean curves and the reference lines (a wide band with few seeds must
    # not squash the curves).
    lines = [line.get_ydata() for line in ax.get_lines()]
    values = np.concatenate([np.asarray(y, dtype=float).ravel() for y in lines])
    values = values[np.isfinite(values)]
    if values.size:
        low, high = values.min(), values.max()
        margin = 0.1 * max(high - low, 0.1)
        ax.set_ylim(low - margin, high + margin)
    ax.set_xlabel("training slots")
    ax.set_ylabel(METRICS["average_reward"])
    ax.set_title(f"{title} (mean, 95% band over seeds)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return save(fig, path)


def _reference_lines(ax: plt.Axes, runs: pd.DataFrame) -> None:
    references = (("optimum", "black", "--"), ("optimum_nora", "tab:brown", "-."))
    for algorithm, colour, style in references:
        if algorithm in set(runs["algorithm"]):
            rows = runs.loc[runs["algorithm"] == algorithm]
            # The exact gain where the solver gives it, else the sampled average reward.
            exact = rows.get("exact_gain", pd.Series(dtype=float)).dropna()
            value = float(exact.mean()) if len(exact) else float(rows["average_reward"].mean())
            ax.axhline(
                value, color=colour, linestyle=style, label=f"{label(algorithm)} ({value:.3f})"
            )
    fixed = runs[runs["algorithm"].isin(["lowest", "middle", "highest"])]
    if len(fixed):
        best = fixed.groupby("algorithm")["average_reward"].mean()
        ax.axhline(
            best.max(),
            color="tab:gray",
            linestyle=":",
            label=f"best fixed speed: {best.idxmax()} ({best.max():.3f})",
        )


def plot_policy(trace: pd.DataFrame, path: Path) -> Path:
    """Fig. 6b: energy level vs time slot for each traced policy, one panel per policy.

    Segments are coloured by the speed flown (their slope is the energy cost); returns are
    marked (triangle: voluntary, cross: forced); the zone flown over is shaded and labelled
    ``z1..z4`` (white: away replacing the battery).

    :param trace: columns ``algorithm, slot, energy, zone, speed, voluntary_return,
        forced_return`` (``energy`` and ``zone`` are -1 while away replacing the battery).
    """
    algorithms = list(dict.fromkeys(trace["algorithm"]))
    fig, axes = plt.subplots(
        len(algorithms), 1, figsize=(8, 3.2 * len(algorithms)), squeeze=False, sharex=True
    )
    for ax, algorithm in zip(axes[:, 0], algorithms, strict=True):
        t = trace[trace["algorithm"] == algorithm].sort_values("slot")
        slots, energy = t["slot"].to_numpy(), t["energy"].to_numpy(dtype=float)
        zones, speeds = t["zone"].to_numpy(), t["speed"].to_numpy()
        _shade_zones(ax, slots, zones)
        for i in range(len(slots) - 1):
            if energy[i] >= 0 and energy[i + 1] >= 0:
                ax.plot(slots[i : i + 2], energy[i : i + 2], linewidth=2.5,
                        color=SPEED_COLOURS.get(int(speeds[i]), "k"))  # fmt: skip
        vol, forced = t["voluntary_return"].to_numpy(bool), t["forced_return"].to_numpy(bool)
        ax.plot(slots[vol], energy[vol], "v", color="tab:red", markersize=8, label="return")
        ax.plot(
            slots[forced], energy[forced], "x", color="black", markersize=8, label="forced return"
        )
        ax.set_ylabel("energy level (units)")
        ax.set_title(label(algorithm), pad=14)
        ax.grid(alpha=0.3)
    handles = [
        plt.Line2D([], [], color=c, label=f"speed {v} m/slot")
        for v, c in SPEED_COLOURS.items()
        if v
    ]
    handles += [
        plt.Line2D([], [], marker="v", color="tab:red", linestyle="", label="return"),
        plt.Line2D([], [], marker="x", color="k", linestyle="", label="forced return"),
    ]
    axes[0, 0].legend(handles=handles, fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("time slot")
    fig.suptitle("Fig. 6b: energy level vs time slot on $M_S$")
    return save(fig, path)


def _shade_zones(ax: plt.Axes, slots: np.ndarray, zones: np.ndarray) -> None:
    """Shade each stretch of slots spent in one zone (white: away at the station)."""
    start = 0
    for i in range(1, len(slots) + 1):
        if i == len(slots) or zones[i] != zones[start]:
            zone = int(zones[start])
            if zone >= 0:
                ax.axvspan(slots[start], slots[i - 1] + 1, color=ZONE_COLOURS[zone % 4],
                           alpha=0.3, linewidth=0)  # fmt: skip
                ax.text((slots[start] + slots[i - 1] + 1) / 2, 1.0, f"z{zone + 1}",
                        transform=ax.get_xaxis_transform(), ha="center", va="bottom",
                        fontsize=7)  # fmt: skip
            start = i


def plot_sweep(runs: pd.DataFrame, sweep: str, path: Path) -> Path:
    """Figs. 7-10: average reward, throughput and energy per slot vs the swept parameter,
    mean over seeds with its 95% t-interval (error bars; none for one seed) for each
    algorithm, ``n`` (seeds per setting) in the legend.

    :param runs: one row per run: ``algorithm, value, average_reward, throughput,
        energy_per_slot``.
    """
    figure, axis_label = SWEEP_AXES[sweep]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    order = [a for a in STYLES if a in set(runs["algorithm"])]
    order += [a for a in dict.fromkeys(runs["algorithm"]) if a not in order]
    for ax, (metric, metric_label) in zip(axes, METRICS.items(), strict=True):
        for index, algorithm in enumerate(order):
            group = runs[runs["algorithm"] == algorithm]
            stats = group.groupby("value")[metric].agg(["mean", "std", "count"]).sort_index()
            colour, marker, style = STYLES.get(algorithm, (f"C{index % 10}", "o", "-"))
            counts = stats["count"].astype(int)
            half = t_quantile(np.maximum(counts - 1, 1)) * stats["std"].fillna(0.0)
            half = np.where(counts > 1, half / np.sqrt(counts), 0.0)
            n = (
                f"n={counts.min()}"
                if counts.min() == counts.max()
                else f"n={counts.min()}-{counts.max()}"
            )
            ax.errorbar(
                stats.index,
                stats["mean"],
                yerr=half,
                color=colour,
                marker=marker,
                linestyle=style,
                markersize=5,
                capsize=2,
                label=f"{label(algorithm)} ({n})",
            )
        ax.set_xlabel(axis_label)
        ax.set_ylabel(metric_label)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 5), fontsize=9,
               bbox_to_anchor=(0.5, -0.12))  # fmt: skip
    fig.suptitle(f"{figure}: varying {axis_label} (mean over seeds; bars: 95% t-interval)")
    return save(fig, path)


def plot_discount(runs: pd.DataFrame, path: Path) -> Path:
    """The gamma-discounted optimum, scored by average reward, vs the average-reward optimum
    and the lowest fixed speed on ``M_S``.

    :param runs: rows of ``optimum_discounted`` (``value`` = gamma), ``optimum``, ``lowest``.
    """
    fig, ax = plt.subplots(figsize=(6.5, 4))
    disc = runs[runs["algorithm"] == "optimum_discounted"].sort_values("value")
    ax.semilogx(
        1 - disc["value"],
        disc["average_reward"],
        "P-",
        color="tab:olive",
        label="exact discounted optimum: average reward (simulated)",
    )
    if "exact_gain" in disc and disc["exact_gain"].notna().any():
        ax.semilogx(1 - disc["value"], disc["exact_gain"], "o", mfc="none", color="black",
                    markersize=9, label="same policy: exact average reward (solver)")  # fmt: skip
    ax.invert_xaxis()
    for algorithm, style in (("optimum", "--"), ("lowest", ":")):
        rows = runs[runs["algorithm"] == algorithm]
        if len(rows):
            value = rows["average_reward"].mean()
            ax.axhline(
                value,
                color=STYLES[algorithm][0],
                linestyle=style,
                label=f"{label(algorithm)} ({value:.3f})",
            )
    ax.set_xlabel(r"$1-\gamma$ (discount factor $\gamma$ = 0.9 at the left end)")
    ax.set_ylabel(METRICS["average_reward"])
    ax.set_title(r"$M_S$: the $\gamma$-discounted optimum vs the average-reward optimum")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return save(fig, path)


def plot_return_reward(config: Any, path: Path) -> Path:
    """Fig. 4: the battery replacement reward (eq. 4, clipped at ``r_b_floor``) over the
    residual energy ``e`` (units) and the distance ``l`` to the station (m, up to the loop's
    farthest point), with its zero contour and the distances of the loop's positions."""
    from envs.model import return_reward

    energy = np.arange(config.E + 1)
    farthest = float(config.model.distance.max())
    distance = np.linspace(0.0, farthest, 200)
    reward = return_reward(config, energy[None, :], distance[:, None])
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    mesh = ax.pcolormesh(energy, distance, reward, shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="return reward $r_b$")
    if reward.min() < 0 < reward.max():
        contour = ax.contour(energy, distance, reward, levels=[0.0], colors="white")
        ax.clabel(contour, fmt="$r_b = 0$", fontsize=8)
    ax.set_xlabel("residual energy $e$ (units)")
    ax.set_ylabel("distance to the station $l$ (m)")
    ax.set_title("Fig. 4: the battery replacement reward (eq. 4)")
    return save(fig, path)


def plot_scenarios(configs: dict[str, Any], path: Path) -> Path:
    """Fig. 5: the layout of each scenario (loop by zone with its arrival probability, the
    station, the UAV at its start ``s = 0, e = E``), one panel per ``{name: UAVConfig}``."""
    from envs import UAVDataCollectionEnv
    from envs.rendering import render_frame

    fig, axes = plt.subplots(1, len(configs), figsize=(4.2 * len(configs), 4.4))
    for ax, (name, config) in zip(np.atleast_1d(axes), configs.items(), strict=True):
        env = UAVDataCollectionEnv(config)
        env.reset(seed=0)
        ax.imshow(render_frame(env, size_px=400))
        ax.set_title(name)
        ax.set_axis_off()
    fig.suptitle("Fig. 5: the source MDP and the two target MDPs")
    return save(fig, path)


def plot_cycle_strip(trace: pd.DataFrame, config: Any, path: Path, frames: int = 6) -> Path:
    """A frame strip per traced policy (Fig. 6b's trace): the env's own ``rgb_array`` picture
    at ``frames`` slots evenly spaced over its first battery cycle (from slot 0 to its first
    return, voluntary or forced), one row per algorithm, the learner beside the optimum.

    :param trace: rows of :func:`~sb3_d3ql.experiments.runners.policy_trace` with a column
        ``algorithm``.
    """
    from envs import UAVDataCollectionEnv
    from envs.rendering import render_frame

    algorithms = list(dict.fromkeys(trace["algorithm"]))
    fig, axes = plt.subplots(
        len(algorithms), frames, figsize=(2.6 * frames, 2.9 * len(algorithms)), squeeze=False
    )
    env = UAVDataCollectionEnv(config)
    for row, algorithm in zip(axes, algorithms, strict=True):
        rows = trace[trace["algorithm"] == algorithm].sort_values("slot")
        returns = rows[rows["voluntary_return"] | rows["forced_return"]]
        end = int(returns["slot"].iloc[0]) if len(returns) else int(rows["slot"].max())
        for ax, slot in zip(row, np.linspace(0, end, frames).round().astype(int), strict=True):
            at = rows[rows["slot"] == slot].iloc[0]
            env.reset(options={"state": (int(at["position"]), max(int(at["energy"]), 0))})
            ax.imshow(render_frame(env, size_px=260))
            ax.set_title(f"{label(algorithm)}\nslot {slot}, {int(at['speed'])} m/slot", fontsize=8)
            ax.set_axis_off()
    fig.suptitle("One battery cycle, slot 0 to the first return")
    return save(fig, path)
