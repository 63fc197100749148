"""Exact solver speed and memory on ``M_S`` and on ``M_S`` with ``E = 1000``, plus its figures.

Run: ``python benchmarks/solver.py [--slots N] [--skip-large]``. For each solve it prints the
wall time, the peak traced heap (tracemalloc: numpy allocations included), the iterations and
whether it converged; the targets are ``M_S`` average under 30 s and under 1 GiB. As a
machine-speed yardstick measured in the same run, it times ``envs.evaluate`` of the lowest-speed
baseline over ``--slots`` slots and prints each solve's time as a multiple of it.

Then the figures: the optimal gain (average reward per slot), the best NoRA gain, the exact
average reward of the gamma = 0.9 and 0.99 discount-optimal policies (and the same, simulated
by ``envs.evaluate`` over ``--slots`` slots), the fixed-speed baselines, the returns, throughput
and energy of the optimum, the NoRA optimum and the gamma = 0.9 policy over the simulated slots,
and the gamma = 0.99 Q-values at four states (return, slow, mid, fast).
"""

from __future__ import annotations

import argparse
import time
import tracemalloc
from collections.abc import Callable
from typing import Any

from envs import UAVConfig, evaluate, fixed_speed_policies, solve
from envs.model import UAVModel

Q_STATES = ((10, 300), (70, 200), (150, 150), (0, 30))


def measured(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """``(result, seconds, peak MiB of traced heap)`` of ``fn()``."""
    tracemalloc.start()
    start = time.perf_counter()
    try:
        result = fn()
        seconds = time.perf_counter() - start
        peak = tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()
    return result, seconds, peak


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--slots", type=int, default=100_000, help="slots simulated per policy")
    parser.add_argument("--skip-large", action="store_true", help="skip the E = 1000 solve")
    args = parser.parse_args(argv)

    source = UAVConfig.source()
    lowest = fixed_speed_policies(source)["lowest"]
    start = time.perf_counter()
    evaluate(lowest, source, n_slots=args.slots, seed=0)
    yardstick = time.perf_counter() - start
    print(f"yardstick: evaluate(lowest, M_S, {args.slots} slots) = {yardstick:.2f} s")

    jobs = {
        "M_S average": lambda: solve(source),
        "M_S average NoRA": lambda: solve(source, allow_return=False),
        "M_S discounted 0.9": lambda: solve(source, "discounted", gamma=0.9),
        "M_S discounted 0.99": lambda: solve(source, "discounted", gamma=0.99),
    }
    if not args.skip_large:
        jobs["M_S E=1000 average"] = lambda: solve(source.replace(E=1000))
    results = {}
    header = f"{'solve':<22}{'states':>9}{'seconds':>9}{'x yard':>8}{'peak MiB':>10}{'iters':>7}"
    print(header + "  converged")
    for name, job in jobs.items():
        result, seconds, peak = measured(job)
        results[name] = result
        print(
            f"{name:<22}{result.table.n_states:>9}{seconds:>9.2f}{seconds / yardstick:>8.2f}"
            f"{peak:>10.1f}{result.iterations:>7}  {result.converged}"
        )

    print("\nfigures on M_S (average reward per slot, from s = 0, e = E):")
    opt, nora = results["M_S average"], results["M_S average NoRA"]
    print(f"  optimum gain            {opt.gain:.6f}  bounds {opt.gain_bounds}")
    below = 100 * (1 - nora.gain / opt.gain)
    print(f"  NoRA optimum gain       {nora.gain:.6f}  ({below:.2f}% below the optimum)")
    discounted_runs = {}
    for gamma in (0.9, 0.99):
        disc = results[f"M_S discounted {gamma}"]
        discounted_runs[gamma] = evaluate(disc.policy, source, n_slots=args.slots, seed=0)
        sim = discounted_runs[gamma].average_reward
        print(
            f"  gamma={gamma} policy      exact {disc.policy_gain():.6f}  "
            f"simulated {sim:.6f} ({args.slots} slots)"
        )
    optimum_run = evaluate(opt.policy, source, n_slots=args.slots, seed=0)
    print(f"  optimum, simulated      {optimum_run.average_reward:.6f} ({args.slots} slots)")
    for name, policy in fixed_speed_policies(source).items():
        exact = policy.exact_gain(opt.table)
        ratio = f"{opt.gain / exact:.3f}" if exact > 0 else "n/a"
        print(f"  always {name:<8}         exact {exact:.6f}  (optimum / it = {ratio})")
    if "M_S E=1000 average" in results:
        print(f"  E=1000 optimum gain     {results['M_S E=1000 average'].gain:.6f}")
    print(
        f"\nbehaviour over {args.slots} simulated slots (returns voluntary/forced, throughput "
        "pkt/slot, energy units/slot, mean energy at return):"
    )
    behaving = {
        "optimum": optimum_run,
        "NoRA optimum": evaluate(
            nora.policy, source.replace(allow_return=False), n_slots=args.slots, seed=0
        ),
        "gamma=0.9 policy": discounted_runs[0.9],
    }
    for name, run in behaving.items():
        print(
            f"  {name:<18}{run.voluntary_returns:>6}/{run.forced_returns:<6}"
            f"{run.throughput:>8.4f}{run.energy_per_slot:>8.4f}{run.mean_energy_at_return:>7.1f}"
        )
    e_back = round(optimum_run.mean_energy_at_return)
    print(
        f"  eq. 4 reward of a return at the station with e = {e_back}: "
        f"{float(UAVModel(source).return_reward(e_back, 0)):.3f}"
    )
    disc = results["M_S discounted 0.99"]
    print(f"\ngamma=0.99 Q-values (return, slow, mid, fast); residual {disc.residual:.2e}:")
    for s, e in Q_STATES:
        print(f"  (s={s:>3}, e={e:>3}): " + ", ".join(f"{q:.3f}" for q in disc.q(s, e)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
