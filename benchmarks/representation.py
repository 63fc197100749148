"""How well the D3QL network can represent the exact Q-values of the UAV decision view, with and
without an input encoding: a supervised fit, no reinforcement learning.

For each setting, the exact 0.998-discounted Q-values of 15-m decisions (value iteration on
``envs.build_decision_table``; each decision's reward is its expected sum, discounted by
``gamma ** slots`` to the next decision) are the regression targets of the shipped entry's
network (:class:`sb3_d3ql.d3ql.policies.DuelingQNetwork` from the entry's ``policy_kwargs``,
built by ``D3QL``), less the mean of the states' values. The network is fitted by Adam (the
entry's learning rate) on the Huber loss, ``--steps`` minibatches of 256 working states drawn
uniformly with ``e >= 1`` (as exploring starts draw them), then scored on the lattice of the
states 15-m decisions reach from ``(0, E)`` (positions on the multiples of 15 m, energies
``E - 3 k`` >= 1, ``envs.wrappers.decision_lattice``):

- ``q_rms``: root mean square of the fitted Q-values' error;
- ``advantage_rms``: the same for ``Q(s, a) - max_a Q(s, a)``, which decides the policy;
- ``agreement``: the share of those states whose greedy action is the exact one;
- ``greedy_ratio``: the reward per slot of the fitted network's greedy decisions from
  ``(0, E)`` (``envs.decision_policy_gain``) over the exact decision-view optimum.

One row per (setting, encoding) in ``--out``/representation.csv and a Markdown table in
representation.md. This measures the network, not a learner: the targets are exact.

Run: ``python benchmarks/representation.py --settings p3=0.1 M_S t_b=40 --steps 20000 --out
docs/results`` (one torch thread, under a minute per fit).
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np
import torch as th

from envs import SOURCE_ENV_ID
from envs.decision_solver import build_decision_table, decision_policy_gain, solve_decisions
from envs.wrappers import decision_lattice, make_decision_env
from sb3_d3ql import D3QL, zoo
from sb3_d3ql.experiments.presets import setting_config

GAMMA = 0.998
SEGMENT = 15
BATCH = 256
#: Encodings compared: the network's ``policy_kwargs`` (``"entry"``: the shipped entry's).
ENCODINGS = {
    "raw": "dict(net_arch=[128, 128], dueling_aggregation='mean')",
    "entry": None,
}
FIELDS = ["setting", "encoding", "steps", "q_rms", "advantage_rms", "agreement",
          "greedy_ratio", "fit_seconds"]  # fmt: skip


def exact_q(config) -> tuple[np.ndarray, object]:
    """``(Q, table)``: the exact ``GAMMA``-discounted Q-values ``(n_working, n_actions)`` of
    ``SEGMENT``-metre decisions over the working states, and the decision table."""
    table = build_decision_table(config, SEGMENT)
    n = table.slots.n_working
    reward, succ = table.reward[:n], table.next_state[:n]
    discount = GAMMA ** table.duration[:n]
    values = np.zeros(n)
    for _ in range(100_000):
        q = reward + discount * values[succ]
        new = q.max(axis=1)
        if np.abs(new - values).max() < 1e-8:
            break
        values = new
    return reward + discount * new[succ], table


def fit(config, policy_kwargs: str, steps: int, seed: int = 0) -> dict[str, float]:
    """Fit the network of ``policy_kwargs`` to ``config``'s exact Q-values; its scores."""
    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    q, table = exact_q(config)
    target = th.as_tensor(q - q.max(axis=1).mean(), dtype=th.float32)
    E = config.E
    n = len(q)
    s, e = np.arange(n) // (E + 1), np.arange(n) % (E + 1)
    obs = th.as_tensor(np.c_[config.model.obs_xy[s], e / E], dtype=th.float32)
    kwargs = zoo.policy_kwargs(policy_kwargs)  # the zoo's string form
    model = D3QL("MlpPolicy", make_decision_env(config), policy_kwargs=kwargs, seed=seed)
    net = model.q_net
    learning_rate = float(zoo.entry("d3ql", SOURCE_ENV_ID)["learning_rate"])
    optimizer = th.optim.Adam(net.parameters(), lr=learning_rate)
    drawn = np.flatnonzero(e >= 1)
    start = time.perf_counter()
    for _ in range(steps):
        batch = th.as_tensor(rng.choice(drawn, BATCH))
        loss = th.nn.functional.smooth_l1_loss(net(obs[batch]), target[batch])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    seconds = time.perf_counter() - start
    with th.no_grad():
        fitted = net(obs).numpy().astype(np.float64)
    metres, units = decision_lattice(config, segment=SEGMENT)
    visited = (s % metres == 0) & ((E - e) % units == 0) & (e >= 1)
    exact = target.numpy().astype(np.float64)
    advantage_error = (fitted - fitted.max(1, keepdims=True)) - (
        exact - exact.max(1, keepdims=True)
    )
    policy = np.full(table.slots.n_states, int(config.allow_return), dtype=np.int64)
    policy[:n] = fitted.argmax(axis=1)
    start_state = int(table.slots.working_index(0, E))
    greedy = decision_policy_gain(table, policy, start_state)
    return {
        "q_rms": float(np.sqrt(((fitted - exact)[visited] ** 2).mean())),
        "advantage_rms": float(np.sqrt((advantage_error[visited] ** 2).mean())),
        "agreement": float((fitted.argmax(1) == q.argmax(1))[visited].mean()),
        "greedy_ratio": greedy / float(solve_decisions(config, segment=SEGMENT).gain),
        "fit_seconds": seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--settings", nargs="+", required=True)
    parser.add_argument("--steps", type=int, default=20_000, help="minibatches per fit (>= 1)")
    parser.add_argument("--out", type=Path, default=Path("docs/results"))
    args = parser.parse_args()
    if args.steps < 1:
        parser.error(f"--steps must be an integer >= 1, got {args.steps}")
    th.set_num_threads(1)
    entry = zoo.entry("d3ql", SOURCE_ENV_ID)["policy_kwargs"]
    records = []
    for name in args.settings:
        config = setting_config(name)
        for encoding, kwargs in ENCODINGS.items():
            scores = fit(config, kwargs or entry, args.steps)
            records.append({"setting": name, "encoding": encoding, "steps": args.steps, **scores})
            print(records[-1], flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "representation.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(records)
    lines = [
        "## The network fitted to the exact Q-values of 15-m decisions (`benchmarks/"
        "representation.py`)",
        "",
        f"`raw`: `{ENCODINGS['raw']}`; `entry`: the shipped entry's `{entry}`. "
        f"{args.steps} minibatches of {BATCH}; scored on the states 15-m decisions visit from "
        "`(0, E)`.",
        "",
        "| setting | encoding | Q rms | advantage rms | greedy action agrees | greedy decisions "
        "/ decision optimum |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['setting']} | {r['encoding']} | {r['q_rms']:.2f} | {r['advantage_rms']:.2f} | "
        f"{r['agreement']:.3f} | {r['greedy_ratio']:.3f} |"
        for r in records
    ]
    (args.out / "representation.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
