"""``python -m harness.cli``: the same command line as the ``harness`` console script."""

from harness.cli import main

raise SystemExit(main())
