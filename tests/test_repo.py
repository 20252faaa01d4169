"""Repository hygiene that CI enforces: lint, and README and CI agreeing on the test command."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def ruff() -> str:
    script = Path(sys.executable).with_name("ruff")
    found = str(script) if script.exists() else shutil.which("ruff")
    if found is None:
        pytest.skip("ruff is not installed (pip install -e '.[test]' installs it)")
    return found


def test_ruff_check_is_clean():
    result = subprocess.run(
        [ruff(), "check", "--output-format", "concise", "."],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_readme_gives_the_test_command_that_ci_runs():
    readme = (REPO / "README.md").read_text()
    block = re.search(
        r"<!-- test-command -->\n```\n(.+?)\n```\n<!-- /test-command -->", readme, re.DOTALL
    )
    assert block, "README.md needs the test command between <!-- test-command --> markers"
    command = block.group(1).strip()
    assert "pytest" in command and "pip install" in command
    ci = (REPO / ".ci/run").read_text()
    assert "<!-- test-command -->" in ci  # .ci/run extracts and runs that very block
    assert command in ci  # and its comment names it, for a reader
