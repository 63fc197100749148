"""Where and with how much energy the final models of a screen return (the never-return mode).

For each ``(option set, setting, seed)`` of ``benchmarks/screen.py``'s runs under ``--out``, the
saved final model plays one continuing episode from ``s = 0, e = E`` for ``--slots`` slots
(arrival seed ``1000 + seed``, as the screen scores it), and every return is logged with its
position and the energy left. Beside them, the exact optimal policy of the setting
(``envs.solve``: the yardstick, read here only to describe it) plays the same episode.

Per policy: the ratio to the optimum, chosen and forced returns, the forced ones that start at
the station (``l(s) = 0``), the median energy left at a chosen return (units) and the median
distance of a chosen return (m). A forced return earns 0; a chosen one earns eq. 4,
``c - w3 exp(w4 e) - w5 exp(w6 l)`` (printed for ``e = 1`` at the station).

Run: ``python benchmarks/returns.py --options smart_gps_slotprog_g998_rbf21 --settings t_b=40
--seeds 0 1 --out runs/screen``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import screen

import envs
from envs.model import return_reward
from envs.solver_policy import OptimalPolicy
from envs.uav_env import UAVDataCollectionEnv
from sb3_d3ql import D3QL, zoo


def returns_of(policy: Any, config: envs.UAVConfig, n_slots: int, seed: int) -> dict[str, Any]:
    """Play ``policy`` for ``n_slots`` slots from ``s = 0, e = E`` (``envs.evaluate``); its
    returns, each chosen one as ``(energy left, distance in m)``, each forced one as its
    distance, and its average reward."""
    distance = UAVDataCollectionEnv(config).model.distance
    chosen, forced = [], []

    def log_returns(_: int, info: dict[str, Any]) -> None:
        if info["voluntary_return"]:
            chosen.append((info["energy_at_return"], float(distance[info["position"]])))
        elif info["forced_return"]:
            forced.append(float(distance[info["position"]]))

    result = envs.evaluate(policy, config, n_slots=n_slots, seed=seed, on_step=log_returns)
    return {"average_reward": result.average_reward, "chosen": chosen, "forced": forced}


def row(name: str, found: dict[str, Any], gain: float) -> str:
    chosen, forced = found["chosen"], found["forced"]
    energy = statistics.median(e for e, _ in chosen) if chosen else None
    distance = statistics.median(d for _, d in chosen) if chosen else None
    at_station = sum(d == 0.0 for d in forced)
    cells = [
        name,
        f"{found['average_reward'] / gain:.3f}",
        str(len(chosen)),
        str(len(forced)),
        str(at_station),
        "-" if energy is None else f"{energy:g}",
        "-" if distance is None else f"{distance:.0f}",
    ]
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--options", nargs="+", required=True)
    parser.add_argument("--settings", nargs="+", required=True)
    parser.add_argument("--seeds", nargs="+", type=int, required=True)
    parser.add_argument("--slots", type=int, default=50_000)
    parser.add_argument("--out", type=Path, default=Path("runs/screen"))
    args = parser.parse_args()
    zoo.register()
    sets = screen.option_sets()
    print(
        "| policy | ratio | chosen returns | forced returns | forced at the station | "
        "energy left at a chosen return (median) | distance of a chosen return, m (median) |"
    )
    print("|---|---|---|---|---|---|---|")
    notes = []
    for name in args.settings:
        _, _, config = screen.setting(name)
        solution = envs.solve(config)
        gain = float(solution.gain)
        for seed in args.seeds:
            paths = {}
            for option in args.options:
                run = screen.make_run(args.out, option, name, seed, sets[option])
                path = zoo.model_file(run["folder"], run["algo"], run["env_id"])
                if path.is_file():  # (runs never made are left out)
                    paths[option] = path
            if not paths:
                continue
            arrivals = screen.EVAL_SEED_OFFSET + seed
            optimum = OptimalPolicy(solution.actions, config)
            found = returns_of(optimum, config, args.slots, arrivals)
            print(row(f"optimum, {name}, arrivals {arrivals}", found, gain))
            for option, path in paths.items():
                model = D3QL.load(path, device="cpu")
                found = returns_of(model, config, args.slots, arrivals)
                print(row(f"{option}, {name}, seed {seed}", found, gain))
        at_one = float(return_reward(config, 1, 0.0))
        notes.append(f"{name}: a chosen return with 1 unit at the station earns {at_one:.2f}")
    print()
    print("\n".join(notes))


if __name__ == "__main__":
    main()
