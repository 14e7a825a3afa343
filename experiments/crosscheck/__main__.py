"""``python -m experiments.crosscheck RESULTS.json``: print the README's cross-check table."""

import sys

from experiments.crosscheck.text import main

sys.exit(main())
