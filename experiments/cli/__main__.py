"""``python -m experiments.cli``: the ``raven2-twin`` command line."""

from experiments.cli import main

raise SystemExit(main())
