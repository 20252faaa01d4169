"""Session set-up: compile the Numba kernels once, before any test, so that the processes the
tests start (robot nodes, console loops, CLI runs) load them from the disk cache instead of each
compiling them at once (≈ 1–2 min of CPU each on a first run)."""

from __future__ import annotations


def pytest_sessionstart(session) -> None:
    from app.headless import compile_ahead
    from app.scenario import load_scenario

    compile_ahead(load_scenario("paper"), "tests", batch=True)
