"""Where Numba keeps ductbot's compiled code: one directory per version of the compiled sources.

Numba takes a cached function as valid while the function's own source file is unchanged; it does
not look at the functions it calls. ductbot's compiled functions call, and inline, the dynamics
in `robot_description/compiled.py`: after a change there, the plant period cached for
`bridge/plant_compiled.py` and the headless loop cached for `app/headless/batch.py` would go on
running the old dynamics — found while changing them (the timings did not move), and a `git pull`
or an upgrade would meet the same. (A removed type named in an old cache index even raises at load.)

So `configure()` points Numba's cache at a directory named by a hash of every module with
compiled code (`COMPILED_MODULES`): changed sources, a fresh directory, a first compile (≈ 1–2 min);
the same sources, the same directory, a load in 0.1–0.5 s. The directory is
`$NUMBA_CACHE_DIR/ductbot-<hash>` if the user set NUMBA_CACHE_DIR, else
`$XDG_CACHE_HOME/ductbot/numba-<hash>` (default `~/.cache/ductbot/…`), so an install directory
that is not writable costs nothing. It is set in the environment too, so the processes ductbot
starts (robot node, console loop) use the same one. Old directories are left in place (another
checkout on the machine may use them); delete them freely.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

COMPILED_MODULES = (
    "robot_description/compiled.py",
    "bridge/plant_compiled.py",
    "controller/law_compiled.py",
    "controller/prediction.py",
    "app/headless/batch.py",
)
_ROOT = Path(__file__).resolve().parents[1]
_configured: Path | None = None


def sources_digest() -> str:
    """12 hex digits of the SHA-256 of the compiled modules' sources, in `COMPILED_MODULES`
    order."""
    digest = hashlib.sha256()
    for name in COMPILED_MODULES:
        digest.update(name.encode())
        digest.update((_ROOT / name).read_bytes())
    return digest.hexdigest()[:12]


def cache_dir(environ=os.environ) -> Path:
    """The cache directory for these sources (see the module docstring)."""
    digest = sources_digest()
    user = environ.get("NUMBA_CACHE_DIR", "")
    if user:
        user_path = Path(user)
        if user_path.name in (f"ductbot-{digest}", f"numba-{digest}"):  # a ductbot parent's
            return user_path
        return user_path / f"ductbot-{digest}"
    base = Path(environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "ductbot" / f"numba-{digest}"


def configure() -> Path:
    """Point Numba's cache at `cache_dir()`; call before any `njit(cache=True)` is decorated
    (the compiled modules call it first). Idempotent."""
    global _configured
    if _configured is None:
        path = cache_dir()
        os.environ["NUMBA_CACHE_DIR"] = str(path)
        from numba.core import config

        config.reload_config()  # Numba reads NUMBA_* again when the environment changed
        config.CACHE_DIR = str(path)
        _configured = path
    return _configured
