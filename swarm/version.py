"""The installed version of the swarm-gpvd distribution, for every command's ``--version``."""

from __future__ import annotations

import platform
from importlib import metadata

DISTRIBUTION = "swarm-gpvd"


def version() -> str:
    """The distribution's version, or "unknown" when the sources run without an install."""
    try:
        return metadata.version(DISTRIBUTION)
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def version_text(prog: str) -> str:
    """What ``prog --version`` prints: the command, the distribution, its version and Python's."""
    return f"{prog} ({DISTRIBUTION}) {version()}, Python {platform.python_version()}"
