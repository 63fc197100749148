"""Tabular Q-learning (the paper's Algorithm 1) as an SB3 algorithm."""

from sb3_d3ql.qlearning.qlearning import QLearning, TabularQPolicy

__all__ = ["QLearning", "TabularQPolicy"]
