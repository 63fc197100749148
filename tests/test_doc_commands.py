"""Every ``python benchmarks/NAME.py ...`` command that README.md and ``docs/`` state uses only
flags that the script accepts (a reader who copies one gets a run, not an argparse error)."""

from __future__ import annotations

import functools
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
#: A command in backticks (it may wrap over lines) or a line of a code block.
COMMAND = re.compile(
    r"`(python benchmarks/(\w+)\.py[^`]*)`|^(python benchmarks/(\w+)\.py.*)$", re.M
)
FLAG = re.compile(r"(?<![\w-])(--[a-z][\w-]*)")


def commands() -> list[tuple[str, str, str]]:
    """``(where, script, command)`` of every stated benchmark command."""
    found = []
    for path in DOCS:
        text = path.read_text()
        for m in COMMAND.finditer(text):
            command = m.group(1) or m.group(3)
            script = m.group(2) or m.group(4)
            line = text.count("\n", 0, m.start()) + 1
            found.append((f"{path.relative_to(ROOT)}:{line}", script, " ".join(command.split())))
    return found


@functools.cache
def accepted(script: str) -> frozenset[str]:
    """The long flags of ``benchmarks/<script>.py --help``."""
    path = ROOT / "benchmarks" / f"{script}.py"
    assert path.is_file(), f"no benchmarks/{script}.py"
    help_text = subprocess.run(
        [sys.executable, str(path), "--help"], capture_output=True, text=True, check=True
    ).stdout
    return frozenset(FLAG.findall(help_text))


def test_the_docs_state_benchmark_commands():
    assert len(commands()) >= 20


@pytest.mark.slow
def test_every_benchmark_command_uses_flags_its_script_accepts():
    wrong = [
        f"{where}: {flag} (benchmarks/{script}.py accepts {sorted(accepted(script))})"
        for where, script, command in commands()
        for flag in FLAG.findall(command)
        if flag not in accepted(script)
    ]
    assert not wrong, "benchmark commands with flags their script refuses:\n" + "\n".join(wrong)
