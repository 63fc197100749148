"""Env step speed: raw ``step()`` and inside SB3's ``DummyVecEnv``, plus per-step allocations.

Run: ``python benchmarks/env_step.py [--steps N]``. Prints the median and mean time of one
``step()`` (target: median under 15 us), steps per second raw, through ``gym.make``'s wrappers
and inside ``DummyVecEnv``, and the heap blocks allocated per step (tracemalloc).
"""

from __future__ import annotations

import argparse
import statistics
import time
import tracemalloc

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

import envs  # (importing it registers the ids)

ENV_ID = envs.SOURCE_ENV_ID


def step_times(env: gym.Env, n: int, rng: np.random.Generator) -> list[float]:
    """Wall time of each of ``n`` single steps with random speed actions (seconds)."""
    actions = rng.integers(1, env.action_space.n, n).tolist()
    env.reset(seed=0)
    times, clock = [], time.perf_counter
    for a in actions:
        t0 = clock()
        _, _, terminated, truncated, _ = env.step(a)
        times.append(clock() - t0)
        if terminated or truncated:
            env.reset()
    return times


def steps_per_second(step, reset, n: int, actions: list) -> float:
    reset()
    t0 = time.perf_counter()
    for a in actions:
        step(a)
    return n / (time.perf_counter() - t0)


def allocations_per_step(env: gym.Env, n: int) -> tuple[float, int]:
    """(heap blocks allocated per step, net bytes retained after ``n`` steps)."""
    env.reset(seed=0)
    for _ in range(1000):  # warm caches
        env.step(1)
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    kept = [env.step(1 + i % 3) for i in range(n)]  # keep results: count every block made
    after = tracemalloc.take_snapshot()
    blocks = sum(s.count_diff for s in after.compare_to(before, "filename") if s.count_diff > 0)
    del kept
    base = tracemalloc.get_traced_memory()[0]
    for i in range(n):
        env.step(1 + i % 3)
    retained = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    return blocks / n, retained


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    raw = gym.make(ENV_ID).unwrapped
    wrapped = gym.make(ENV_ID)
    times = step_times(raw, args.steps, rng)
    median_us = statistics.median(times) * 1e6
    print(
        f"raw step(): median {median_us:.2f} us, mean {statistics.fmean(times) * 1e6:.2f} us "
        f"(target: median < 15 us) -> {'OK' if median_us < 15 else 'MISSED'}"
    )
    actions = rng.integers(1, 4, args.steps).tolist()
    raw_sps = steps_per_second(raw.step, lambda: raw.reset(seed=0), args.steps, actions)

    def wrapped_step(a: int) -> None:
        if wrapped.step(a)[3]:  # truncated by the time limit
            wrapped.reset()

    wrap_sps = steps_per_second(wrapped_step, lambda: wrapped.reset(seed=0), args.steps, actions)
    vec = DummyVecEnv([lambda: gym.make(ENV_ID)])
    vec_actions = [np.array([a]) for a in actions]
    vec_sps = steps_per_second(vec.step, vec.reset, args.steps, vec_actions)
    print(
        f"steps/s: raw {raw_sps:,.0f}   gym.make (TimeLimit, checker) {wrap_sps:,.0f}   "
        f"DummyVecEnv {vec_sps:,.0f}   (DummyVecEnv / raw = {vec_sps / raw_sps:.2f})"
    )
    blocks, retained = allocations_per_step(raw, 20_000)
    print(
        f"allocations: {blocks:.1f} heap blocks per step (the observation array, the info "
        f"dict and the step tuple); {retained} bytes retained after 20,000 steps"
    )


if __name__ == "__main__":
    main()
