"""Scales of the paper's evaluation (Section V): the ``quick``, ``paper`` and ``full`` presets.

A :class:`Preset` fixes every budget of ``sb3-d3ql reproduce``: training steps per learner run,
evaluation slots, seeds, the points of the learning curve, and the values of each parameter
sweep (Figs. 7-10). ``paper`` uses the paper's budgets (1.5e5 training steps, the full sweep
ranges, D3QL-TL at half of D3QL's budget in the sweeps, 2 sweep seeds); ``full`` the paper's
budget for every learner and 5 seeds in every figure; ``quick`` runs in minutes on 2 cores
and is what the tests use.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from envs import SCENARIOS, UAVConfig

#: The paper's training budget (slots) of every learner (Section V).
PAPER_BUDGET = 150_000
#: The paper's discount factor (per slot) of its learners (Section V).
PAPER_GAMMA = 0.9

#: Sweeps of Figs. 7-10: name -> (figure, axis label with unit).
SWEEP_AXES: dict[str, tuple[str, str]] = {
    "t_b": ("Fig. 7", "battery replacement time $t_b$ (slots)"),
    "v_r": ("Fig. 8", "return speed $v_r$ (m/slot)"),
    "p3": ("Fig. 9", "packet arrival probability $p_3$ of zone 3"),
    "E": ("Fig. 10", "energy capacity $E$ (units)"),
}

#: The paper's sweep values (Section V-B).
PAPER_SWEEPS: dict[str, tuple[float, ...]] = {
    "t_b": (5, 10, 15, 20, 25, 30, 35, 40, 45, 50),
    "v_r": (1, 2, 3, 4, 5, 6, 7, 8, 9, 10),
    "p3": (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0),
    "E": (100, 200, 300, 400, 500, 600, 700, 800, 900, 1000),
}


def sweep_config(sweep: str, value: float, base: UAVConfig | None = None) -> UAVConfig:
    """The scenario of one sweep point: ``M_S`` with one parameter changed.

    :param sweep: ``"t_b"`` (slots), ``"v_r"`` (m/slot), ``"p3"`` (``p = (0.1, 0.25, p3, 0.15)``)
        or ``"E"`` (energy units).
    :param value: the swept parameter's value.
    :param base: the scenario swept (default ``M_S``).
    """
    base = base or UAVConfig.source()
    if sweep == "p3":
        p = list(base.p)
        if len(p) < 3:
            raise ValueError(f"sweep 'p3' needs a scenario with >= 3 zones, got {len(p)}")
        p[2] = float(value)
        return base.replace(p=tuple(p))
    if sweep in ("t_b", "E"):
        return base.replace(**{sweep: int(value)})
    if sweep == "v_r":
        return base.replace(v_r=float(value))
    raise ValueError(f"unknown sweep {sweep!r}; accepted: {sorted(SWEEP_AXES)}")


def setting_config(name: str) -> UAVConfig:
    """The config of a setting named ``M_S``, ``M_T1``, ``M_T2`` (case-insensitive) or
    ``SWEEP=VALUE`` (``M_S`` with one sweep parameter changed, :func:`sweep_config`)."""
    if name.upper() in {s.upper() for s in SCENARIOS}:
        return UAVConfig.scenario(name)
    sweep, sep, value = name.partition("=")
    if not sep:
        raise ValueError(f"a setting is M_S, M_T1, M_T2 or SWEEP=VALUE, got {name!r}")
    return sweep_config(sweep, float(value))


@dataclass(frozen=True)
class Preset:
    """Budgets of one scale of the evaluation.

    :param name: ``"quick"`` or ``"paper"`` (or a custom name).
    :param train_steps: training slots per learner run; the paper uses 1.5e5.
    :param eval_slots: slots of the long evaluation episode of every policy (``envs.evaluate``).
    :param seeds: seeds of the learner runs (the fixed speeds and the exact optimum are
        deterministic up to the packet draws and run with the first seed only).
    :param curve_points: evaluations along each learning curve (Fig. 6a), evenly spaced,
        the untrained policy (step 0) included.
    :param curve_eval_slots: slots of each learning-curve evaluation.
    :param policy_slots: slots of the learner's policy trace of Fig. 6b.
    :param reference_trace_slots: slots of the exact optimum's trace (long enough to show
        its battery replacement).
    :param sweeps: sweep name -> values (Figs. 7-10).
    :param sweep_train_steps: training slots of the learner runs of the sweeps
        (default ``train_steps``).
    :param sweep_tl_train_steps: training slots of D3QL-TL in the sweeps (default
        ``sweep_train_steps``); its source is the sweep's D3QL run of the same seed.
    :param sweep_seeds: seeds of the sweeps' learner runs (default ``seeds``).
    :param hyperparameters: per-algorithm overrides of the learners' hyperparameters
        (e.g. a shorter ``learning_starts`` for a tiny budget).
    :param transfer_train_steps: training slots of each learner of Fig. 11 on its target
        (the paper: 5e4); the source is the Fig. 6a D3QL run of ``train_steps`` slots.
    :param transfer_curve_points: evaluations along each Fig. 11 curve, slot 0 included.
    :param convergence_controls: more learners of Fig. 6a (algorithm names), e.g. the control
        ``d3ql_from_start``: D3QL from scratch that learns from its first step, as D3QL-TL does.
    :param experience_scale: factor of the paper's experience counts in Fig. 11 (a small
        source gathers few experiences near the station).
    """

    name: str
    train_steps: int
    eval_slots: int
    seeds: tuple[int, ...]
    curve_points: int
    curve_eval_slots: int
    policy_slots: int = 100
    reference_trace_slots: int = 300
    sweeps: dict[str, tuple[float, ...]] = field(default_factory=lambda: dict(PAPER_SWEEPS))
    sweep_train_steps: int | None = None
    sweep_tl_train_steps: int | None = None
    sweep_seeds: tuple[int, ...] | None = None
    hyperparameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    transfer_train_steps: int = 50_000
    transfer_curve_points: int = 11
    experience_scale: float = 1.0
    convergence_controls: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for name in (
            "train_steps",
            "eval_slots",
            "curve_points",
            "curve_eval_slots",
            "transfer_train_steps",
            "transfer_curve_points",
        ):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"Preset.{name} must be an integer >= 1, got {value!r}")
        for name in ("seeds", "sweep_seeds"):
            seeds = getattr(self, name)
            if seeds is None and name == "sweep_seeds":
                continue
            if not seeds or any(not isinstance(s, int) or s < 0 for s in seeds):
                raise ValueError(f"Preset.{name} must be non-empty integers >= 0, got {seeds!r}")
        for name in ("sweep_train_steps", "sweep_tl_train_steps"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, int) or value < 1):
                raise ValueError(f"Preset.{name} must be None or an integer >= 1, got {value!r}")
        unknown = sorted(set(self.sweeps) - set(SWEEP_AXES))
        if unknown:
            raise ValueError(
                f"Preset.sweeps: unknown sweep(s) {unknown}; accepted: {sorted(SWEEP_AXES)}"
            )

    @property
    def sweep_steps(self) -> int:
        """Training slots of a sweep's learner run."""
        return self.sweep_train_steps or self.train_steps

    @property
    def sweep_tl_steps(self) -> int:
        """Training slots of a sweep's D3QL-TL run."""
        return self.sweep_tl_train_steps or self.sweep_steps

    @property
    def sweep_seed_list(self) -> tuple[int, ...]:
        """Seeds of a sweep's learner runs."""
        return self.sweep_seeds or self.seeds

    def replace(self, **overrides: Any) -> Preset:
        """A validated copy with some fields changed."""
        return dataclasses.replace(self, **overrides)


PRESETS: dict[str, Preset] = {
    "quick": Preset(
        name="quick",
        train_steps=3_000,
        eval_slots=3_000,
        seeds=(0,),
        curve_points=3,
        curve_eval_slots=1_000,
        sweeps={"t_b": (5, 50), "v_r": (1, 10), "p3": (0.1, 1.0), "E": (100, 1000)},
        hyperparameters={
            # In decisions: 3000 slots are about 100-250 of them.
            "d3ql": {"learning_starts": 50, "target_update_interval": 50, "buffer_size": 10_000},
        },
        transfer_train_steps=600,
        transfer_curve_points=3,
        experience_scale=0.01,
    ),
    # Seeds 10-14 were never used to choose a hyperparameter (the zoo entries were chosen on
    # seeds 0-4). D3QL-TL learns the sweeps for 7.5e4 slots, the budget after which the
    # paper's D3QL-TL converges (Fig. 6a).
    "paper": Preset(
        name="paper",
        train_steps=PAPER_BUDGET,
        eval_slots=50_000,
        seeds=(10, 11, 12, 13, 14),
        curve_points=16,
        curve_eval_slots=10_000,
        policy_slots=300,
        sweep_tl_train_steps=PAPER_BUDGET // 2,
        sweep_seeds=(10, 11),
    ),
}
# Equal conditions everywhere: the paper's 1.5e5 training slots for every learner (the sweeps'
# D3QL-TL and Fig. 11's target learners too) and seeds 10-14 in every figure.
# Fig. 6a also has D3QL from scratch learning from its first step, as D3QL-TL does (the control
# of what the transferred experiences add).
PRESETS["full"] = PRESETS["paper"].replace(
    name="full",
    sweep_tl_train_steps=None,
    sweep_seeds=None,
    transfer_train_steps=PAPER_BUDGET,
    convergence_controls=("d3ql_from_start",),
)


def get_preset(name: str) -> Preset:
    """The preset called ``name`` (``"quick"``, ``"paper"`` or ``"full"``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; accepted: {sorted(PRESETS)}") from None
