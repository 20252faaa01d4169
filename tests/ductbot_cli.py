"""The installed `ductbot` console script, for the tests that run it as a user would."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest


def ductbot_command() -> list[str]:
    """The venv's `ductbot` script (beside this interpreter), else the one on PATH."""
    script = Path(sys.executable).with_name("ductbot")
    if script.exists():
        return [str(script)]
    found = shutil.which("ductbot")
    if found is None:
        pytest.fail("the ductbot console script is not installed: pip install -e .")
    return [found]
