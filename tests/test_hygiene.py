"""Lint, types, and the README's promises, as tests: CI runs them with everything else."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *cmd], cwd=ROOT, capture_output=True, text=True)


def test_ruff_lint_and_format():
    lint = run("ruff", "check", ".")
    assert lint.returncode == 0, lint.stdout + lint.stderr
    fmt = run("ruff", "format", "--check", ".")
    assert fmt.returncode == 0, fmt.stdout + fmt.stderr


def test_mypy():
    result = run("mypy")
    assert result.returncode == 0, result.stdout + result.stderr


def test_readme_commands_are_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", readme, re.S)
    assert block, "README.md must open with a bash block of the two set-up commands"
    lines = [ln for ln in block.group(1).splitlines() if ln and not ln.startswith("#")]
    assert len(lines) == 2 and lines[0].endswith("fiptr demo") and lines[1].endswith("pytest -q"), lines
    assert lines[1] in (ROOT / ".ci" / "run").read_text()
