"""Where the compiled kernels live on disk (swarm/kernels.py builds and loads them there).

Apart from ``swarm.kernels`` so that a command can look at the cache before it imports numpy and
numba, which takes seconds on a loaded machine: a first run says at once that it compiles
(swarm/compile_progress.py).
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """Where the builds live: ``$SWARM_KERNEL_CACHE``, else ``$XDG_CACHE_HOME`` or ``~/.cache``
    under ``swarm-gpvd/kernels``."""
    env = os.environ.get("SWARM_KERNEL_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "swarm-gpvd" / "kernels"


def numba_cache_dir() -> Path:
    """Where numba's JIT keeps its compiled kernels: ``numba/`` in :func:`cache_dir`. Never next
    to the sources, which for a regular install is site-packages: files written there outlive an
    uninstall and turn ``site-packages/swarm`` into a namespace package that shadows a later
    editable install. ``NUMBA_CACHE_DIR`` in the environment still wins."""
    return cache_dir() / "numba"
