"""`app.loop.compiled_code`: the cache markers and the background compile's failure path (its
success path runs in tests/test_runner.py, test_cli.py, test_zenoh.py and test_browser.py)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from app.loop.assembly import background_compile
from app.loop.compiled_code import BATCH, LOOP, is_cached, mark_cached


def test_markers_say_what_was_compiled_in_this_cache_directory(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert not is_cached(LOOP) and not is_cached(BATCH)
    mark_cached(LOOP)
    assert is_cached(LOOP) and not is_cached(BATCH)
    assert len(list(tmp_path.glob("ductbot-*/ready-loop"))) == 1  # beside Numba's files
    with pytest.raises(ValueError, match="part must be one of"):
        is_cached("everything")


def test_a_failed_background_compile_says_why_and_is_never_ready():
    """A child that cannot compile (here: given no scenario) ends in "failed", its last line
    of stderr in the status; `ready` is never set, so a loop stays on the Python engine."""
    background = background_compile(object())
    try:
        deadline = time.monotonic() + 120.0
        while background.phase == "compiling" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert background.phase == "failed", background.status()
        assert "AttributeError" in background.error, background.error
        assert "staying on the Python engine" in background.status()
        assert not background.ready.is_set()
    finally:
        background.close()


def test_every_module_with_compiled_code_names_the_cache():
    """`numba_cache.COMPILED_MODULES` lists every module that compiles with Numba: one missing
    would keep running its old cached code after a change to the dynamics it inlines."""
    from robot_description.numba_cache import COMPILED_MODULES

    root = Path(__file__).resolve().parents[1]
    compiling = {
        str(path.relative_to(root))
        for folder in ("app", "bridge", "controller", "robot_description")
        for path in (root / folder).rglob("*.py")
        if "@njit" in path.read_text()
    }
    assert compiling == set(COMPILED_MODULES), compiling ^ set(COMPILED_MODULES)
