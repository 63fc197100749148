"""sb3-d3ql: D3QL and transfer learning for Stable-Baselines3 (see the README)."""

from envs.selection import NearStationSelector  # noqa: F401
from sb3_d3ql.cli import version as _installed_version
from sb3_d3ql.common import PrioritizedReplayBuffer, SemiMDPReplayBuffer  # noqa: F401
from sb3_d3ql.common.callbacks import (  # noqa: F401
    GradientStepsPerSlot,
    SlotProgressBar,
    StopTrainingOnSlotBudget,
    UAVMetricsCallback,
)
from sb3_d3ql.common.features import RBFFeaturesExtractor  # noqa: F401
from sb3_d3ql.common.reward_rate import GreedyRewardRate  # noqa: F401
from sb3_d3ql.common.snapshots import KeepBestSnapshot  # noqa: F401
from sb3_d3ql.d3ql import D3QL, DuelingDQNPolicy, DuelingQNetwork  # noqa: F401
from sb3_d3ql.experiments.greedy_snapshot import GreedyEvaluationSnapshot  # noqa: F401
from sb3_d3ql.experiments.learning_curve import LearningCurveCallback  # noqa: F401
from sb3_d3ql.qlearning import QLearning  # noqa: F401
from sb3_d3ql.transfer import (  # noqa: F401
    Experiences,
    ExperienceSelector,
    LearningCurve,
    PredicateSelector,
    TransferCallback,
    TransferGain,
    UniformSelector,
    asymptotic_gain,
    export_experiences,
    jump_start,
    load_experiences,
    time_to_threshold,
)

#: The installed distribution's version (``pyproject.toml``'s, read from the package metadata).
__version__ = _installed_version()
