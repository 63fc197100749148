"""The UAV data-collection domain: config, Gymnasium env, baselines, metrics, exact solver.

Importing this package registers the Gymnasium ids (``--gym-packages envs`` for rl-zoo3):

- ``UAVDataCollection-v0``: the source scenario ``M_S``;
- ``UAVDataCollectionTrajectory-v0``: target ``M_T1`` (trajectory changed);
- ``UAVDataCollectionArrival-v0``: target ``M_T2`` (arrival probabilities changed).

- ``UAVDataCollectionDecisions-v0``: ``M_S`` as decisions for learning
  (:func:`envs.wrappers.make_decision_env`: 15-m decisions, exploring starts, 300 slots per
  episode); ``config="M_T1"`` etc. and config fields as kwargs.

The first three truncate after :data:`MAX_EPISODE_STEPS` slots; ``gym.make(id, t_b=20)`` overrides a
config field and ``gym.make(id, max_episode_steps=N)`` the time limit.
"""

from gymnasium.envs.registration import register, registry

from envs.baselines import FixedSpeedPolicy, fixed_speed_policies
from envs.config import SCENARIOS, UAVConfig
from envs.decision_solver import DecisionSolution, solve_decisions
from envs.evaluation import EvaluationResult, evaluate
from envs.selection import NearStationSelector
from envs.solver import SolverResult, solve
from envs.uav_env import RETURN, UAVDataCollectionEnv

#: The decision-level id for learning (see the module docstring).
DECISION_ENV_ID = "UAVDataCollectionDecisions-v0"

#: Time limit (slots) of the registered ids: about six battery cycles at the lowest speed.
MAX_EPISODE_STEPS = 1000

#: The id of the source scenario ``M_S``: the id the zoo entries are written for.
SOURCE_ENV_ID = "UAVDataCollection-v0"

ENV_IDS = {
    SOURCE_ENV_ID: "M_S",
    "UAVDataCollectionTrajectory-v0": "M_T1",
    "UAVDataCollectionArrival-v0": "M_T2",
}

for _env_id, _scenario in ENV_IDS.items():
    if _env_id not in registry:
        register(
            id=_env_id,
            entry_point="envs.uav_env:UAVDataCollectionEnv",
            kwargs={"config": _scenario},
            max_episode_steps=MAX_EPISODE_STEPS,
        )
if DECISION_ENV_ID not in registry:
    # The time limit counts slots inside the decision wrapper (make_decision_env).
    register(id=DECISION_ENV_ID, entry_point="envs.wrappers:make_decision_env")

__all__ = [
    "DECISION_ENV_ID",
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "RETURN",
    "SCENARIOS",
    "DecisionSolution",
    "EvaluationResult",
    "FixedSpeedPolicy",
    "NearStationSelector",
    "SolverResult",
    "UAVConfig",
    "UAVDataCollectionEnv",
    "evaluate",
    "fixed_speed_policies",
    "solve",
    "solve_decisions",
]
