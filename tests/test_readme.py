"""The README's Python examples run as a reader runs them: in order, in one namespace, in an
empty working directory (the transfer example loads the files the D3QL example saves).

Only the budgets are scaled down, by the substitutions of :data:`SUBSTITUTIONS`, each of which
must apply (a README whose budgets changed fails here until the table follows it). Nothing
else of the examples is changed, so an example that is refused or raises fails the test.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"

#: ``(README text, replacement, why)``: every occurrence is replaced, and each must occur.
SUBSTITUTIONS: tuple[tuple[str, str, str], ...] = (
    ("n_slots=100_000", "n_slots=2_000", "envs.evaluate of a fixed-speed policy: 2000 slots"),
    ("n_slots=50_000", "n_slots=2_000", "envs.evaluate of a trained model: 2000 slots"),
    ("    50_000,\n", "    400,\n", "learn(): at most 400 decisions instead of the entry's 50 000"),
    (
        "StopTrainingOnSlotBudget(150_000, progress=True)",
        "StopTrainingOnSlotBudget(3_000, progress=True)",
        "source: 3000 slots",
    ),
    (
        "StopTrainingOnSlotBudget(50_000, progress=True)",
        "StopTrainingOnSlotBudget(2_000, progress=True)",
        "target: 2000 slots",
    ),
    ("learning_starts=1000", "learning_starts=50", "gradient steps within the short budget"),
    ("max_episode_steps=10_000", "max_episode_steps=1_000", "evaluate_policy: 1000-slot episodes"),
    (
        "evaluate_policy(model, env)",
        "evaluate_policy(model, env, n_eval_episodes=1)",
        "evaluate_policy: one episode instead of 10",
    ),
    ("n_experiences=1000", "n_experiences=10", "the short source has fewer near-station rows"),
)


def readme_blocks(text: str) -> list[tuple[int, str]]:
    """``(first line, code)`` of each ```python block, in the order of the README."""
    return [
        (text.count("\n", 0, m.start()) + 2, m.group(1))
        for m in re.finditer(r"^```python\n(.*?)^```", text, re.M | re.S)
    ]


def scaled(blocks: list[tuple[int, str]]) -> list[tuple[int, str]]:
    """``blocks`` with :data:`SUBSTITUTIONS` applied; each must occur in some block."""
    out = list(blocks)
    for old, new, why in SUBSTITUTIONS:
        assert any(old in code for _, code in out), (
            f"substitution {old!r} ({why}) matches no README example: update SUBSTITUTIONS"
        )
        out = [(line, code.replace(old, new)) for line, code in out]
    return out


def run_blocks(blocks: list[tuple[int, str]]) -> dict:
    """Run the blocks in one namespace, as one reader's session; the first failing block raises
    with its README line in the traceback."""
    namespace: dict = {"__name__": "__readme__"}
    for line, code in blocks:
        exec(compile(code, f"README.md (block at line {line})", "exec"), namespace)
    return namespace


@pytest.fixture
def one_thread():
    """One torch thread: the small networks gain nothing from more, and a busy machine's
    contention would multiply the run time."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.slow
def test_readme_examples_run_in_order(tmp_path, monkeypatch, one_thread):
    blocks = readme_blocks(README.read_text())
    assert len(blocks) >= 3, "the README's environment, D3QL and transfer examples"
    monkeypatch.chdir(tmp_path)
    namespace = run_blocks(scaled(blocks))
    # The D3QL example saved what the transfer example loaded, and the target trained
    assert (tmp_path / "d3ql_ms.zip").is_file()
    assert (tmp_path / "d3ql_ms_buffer.pkl").is_file()
    # ... and both learners took gradient steps (the budgets leave room for training)
    for name in ("model", "target"):
        assert namespace[name]._n_updates > 0, name
