"""``python -m bridge``: the ``swarm-bridge`` command (bridge/cli.py)."""

import sys

from bridge.cli import main

sys.exit(main())
