"""``python -m deploy``: the same as the ``deploy`` command."""

import sys

from .cli import main

sys.exit(main())
