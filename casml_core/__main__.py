"""``python -m casml``: the ``casml`` command (see :mod:`casml.runs.cli`)."""

from __future__ import annotations

import sys

from casml.runs.cli.app import main

if __name__ == "__main__":
    sys.exit(main())
