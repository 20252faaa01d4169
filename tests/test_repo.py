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


def test_readme_is_short_and_its_code_pointers_exist():
    """README stays a newcomer's page (≤ 350 lines: how a figure was reached belongs in the
    docstring of the code it explains) and every file or folder it points at is there."""
    readme = (REPO / "README.md").read_text()
    assert len(readme.splitlines()) <= 350, len(readme.splitlines())
    pointers = set(
        re.findall(r"\b((?:app|bridge|controller|robot_description|tests)/[\w/.-]*)", readme)
    )
    missing = [p for p in sorted(pointers) if not (REPO / p.rstrip(".")).exists()]
    assert not missing, missing


def test_no_import_cycle_even_through_function_local_imports():
    """The first-party import graph — every import, at the top of a module or inside a
    function — has no cycle (a cycle hidden behind a local import is still one)."""
    import ast

    roots = ("app", "bridge", "controller", "robot_description")
    modules = {}
    for root in roots:
        for path in (REPO / root).rglob("*.py"):
            parts = path.relative_to(REPO).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path

    def owner(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    edges = {name: set() for name in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            else:
                continue
            for target in filter(None, map(owner, targets)):
                if target != name and not name.startswith(target + "."):  # a package's own
                    edges[name].add(target)
    state: dict[str, int] = {}  # 1 on the path, 2 done

    def visit(name: str, path: list[str]) -> list[str] | None:
        state[name] = 1
        for target in sorted(edges[name]):
            if state.get(target) == 1:
                return [*path[path.index(target) :], target] if target in path else [name, target]
            if target not in state and (cycle := visit(target, [*path, target])):
                return cycle
        state[name] = 2
        return None

    for name in sorted(modules):
        if name not in state and (cycle := visit(name, [name])):
            raise AssertionError(" → ".join(cycle))
