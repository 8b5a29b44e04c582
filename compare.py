"""Compare picking methods across occlusion states: ``python compare.py --states all``.

A thin command line over :mod:`harness.compare` (the same as the ``strawberry-compare`` console
script; both are :func:`harness.cli.main`, where the options are documented).
"""

from __future__ import annotations

import sys

from harness.cli import build_parser, main  # noqa: F401  (build_parser: for readers of the options)

if __name__ == "__main__":
    sys.exit(main())
