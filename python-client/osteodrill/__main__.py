"""``python -m osteodrill``: the command line (:mod:`osteodrill.cli`)."""

import sys

from .cli import main, missing_extra

__all__ = ["main", "missing_extra"]

if __name__ == "__main__":
    sys.exit(main())
