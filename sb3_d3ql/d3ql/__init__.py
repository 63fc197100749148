"""D3QL (deep dueling double Q-learning) for Stable-Baselines3: the algorithm and its policies."""

from sb3_d3ql.d3ql.d3ql import D3QL
from sb3_d3ql.d3ql.policies import (
    CnnPolicy,
    DuelingDQNPolicy,
    DuelingQNetwork,
    MlpPolicy,
    MultiInputPolicy,
    dueling_aggregate,
)

__all__ = [
    "D3QL",
    "CnnPolicy",
    "DuelingDQNPolicy",
    "DuelingQNetwork",
    "MlpPolicy",
    "MultiInputPolicy",
    "dueling_aggregate",
]
