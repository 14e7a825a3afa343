"""``python -m experiments.campaign REPORT.json``: print the README's floors table of a report."""

from experiments.campaign.tables import main

raise SystemExit(main())
