"""``rgb_array`` frames of the UAV env, drawn with matplotlib's Agg canvas."""

from __future__ import annotations

from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from envs.config import UAVConfig
    from envs.model import UAVModel


class RenderedEnv(Protocol):
    """What :func:`render_frame` reads of the env (:class:`envs.uav_env.UAVDataCollectionEnv`).

    A structural type rather than an import of :mod:`envs.uav_env`, which imports this module
    (``render()``): the dependency goes one way, env -> rendering.
    """

    config: UAVConfig
    model: UAVModel

    @property
    def state(self) -> tuple[int, int, int]:
        """``(s, e, slots_left)``: position (m), energy (units), replenishing slots to come."""
        ...


#: Zone colours (cycled when there are more zones).
ZONE_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:olive")


def render_frame(env: RenderedEnv, size_px: int = 400) -> np.ndarray:
    """A ``(size_px, size_px, 3)`` uint8 picture: the loop coloured by zone (with ``p``), the
    station, the UAV (or where it will resume, hollow, while replenishing) and its energy."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cfg, model = env.config, env.model
    s, e, slots_left = env.state
    fig = Figure(figsize=(4, 4), dpi=size_px / 4)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.08, 0.84, 0.8))
    xy = np.vstack([model.xy, model.xy[:1]])
    for z in range(len(cfg.zone_lengths)):
        idx = np.flatnonzero(model.zone == z)
        seg = xy[np.append(idx, idx[-1] + 1)]
        ax.plot(
            *seg.T,
            lw=4,
            color=ZONE_COLOURS[z % len(ZONE_COLOURS)],
            label=f"zone {z + 1}: p={cfg.p[z]:g}",
        )
    ax.plot(*cfg.station, marker="s", ms=10, color="black", label="station")
    x, y = model.xy[s]
    if slots_left:
        ax.plot(x, y, marker="o", ms=12, mfc="none", mec="red")
        status = f"replacing battery: {slots_left} slot(s) left"
    else:
        ax.plot(x, y, marker="o", ms=12, color="red")
        status = f"s={s} m  energy {e}/{cfg.E}"
    ax.set_title(status, fontsize=9)
    ax.set_aspect("equal")
    margin = 0.1 * max(np.ptp(model.xy, axis=0).max(), 1.0)
    ax.set_xlim(model.xy[:, 0].min() - margin, model.xy[:, 0].max() + margin)
    ax.set_ylim(model.xy[:, 1].min() - margin, model.xy[:, 1].max() + margin)
    ax.legend(loc="center", fontsize=7)
    # Energy bar along the top edge.
    bar = fig.add_axes((0.08, 0.92, 0.84, 0.04))
    bar.barh(0, 0 if slots_left else e / cfg.E, color="gold")
    bar.set_xlim(0, 1)
    bar.set_axis_off()
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
