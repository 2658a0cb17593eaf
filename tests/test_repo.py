"""The README and CI agree, and the README's task table is the generated one."""

from __future__ import annotations

import re
from pathlib import Path

from r3l_torchrl.cli import main, task_table

ROOT = Path(__file__).resolve().parents[1]


def _readme_block(marker: str) -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(rf"<!-- {marker} -->\s*```(?:bash|sh)?\n(.*?)\n```", text, re.S)
    assert m, f"README has no block after <!-- {marker} -->"
    return m.group(1).strip()


def test_ci_runs_exactly_the_readme_test_command():
    command = _readme_block("test-command")
    ci = (ROOT / ".ci" / "run").read_text()
    assert command in ci.splitlines(), "the README's test command must be a line of .ci/run"
    assert "pip install torch==2.13.0" in ci.split(command)[0] or "torch==2.13.0" in command


def test_readme_task_table_is_generated_from_the_task_specs():
    assert task_table() in (ROOT / "README.md").read_text()


def test_cli_demo_runs(capsys):
    assert main(["demo", "--task", "r3l/PendulumSparse-v0"]) == 0
    out = capsys.readouterr().out
    assert "identical: True" in out and "exactly: True" in out
