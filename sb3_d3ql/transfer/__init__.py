"""Transfer learning for SB3 off-policy algorithms (the paper's D3QL-TL, Section IV-C).

- :class:`TransferCallback`: experience, policy or hybrid transfer at the start of training;
- :func:`load_experiences` / :func:`export_experiences`: one loader for every experience
  format, and the documented ``.npz`` experience file;
- selectors (:class:`PredicateSelector`, :class:`UniformSelector`; the UAV domain's
  ``envs.selection.NearStationSelector``) choosing which experiences to transfer;
- the TL metrics :func:`jump_start`, :func:`asymptotic_gain`, :func:`time_to_threshold`.
"""

from sb3_d3ql.transfer.callback import MODES, TransferCallback
from sb3_d3ql.transfer.experiences import (
    Experiences,
    export_experiences,
    load_experiences,
    save_experiences,
)
from sb3_d3ql.transfer.metrics import (
    LearningCurve,
    TransferGain,
    asymptotic_gain,
    jump_start,
    steps_to_threshold,
    time_to_threshold,
)
from sb3_d3ql.transfer.policy import transfer_policy
from sb3_d3ql.transfer.selection import (
    ExperienceSelector,
    PredicateSelector,
    UniformSelector,
    select_experiences,
)

__all__ = [
    "MODES",
    "ExperienceSelector",
    "Experiences",
    "LearningCurve",
    "PredicateSelector",
    "TransferCallback",
    "TransferGain",
    "UniformSelector",
    "asymptotic_gain",
    "export_experiences",
    "jump_start",
    "load_experiences",
    "save_experiences",
    "select_experiences",
    "steps_to_threshold",
    "time_to_threshold",
    "transfer_policy",
]
