"""Session hooks: the agents' ahead-of-time kernel build (``swarm.kernels``) starts in the
background when the session starts, if it is missing, so that the agent processes the tests
start find it (or wait for it, not build it each); the session waits for it at the end."""

from __future__ import annotations

import os

_build = None


def pytest_sessionstart(session) -> None:
    global _build
    from swarm import kernels

    if os.environ.get("SWARM_KERNELS") != "jit" and not kernels.build_path().exists():
        _build = kernels.start_build()


def pytest_sessionfinish(session, exitstatus) -> None:
    if _build is not None:
        from swarm import kernels

        kernels.finish_build(_build)
