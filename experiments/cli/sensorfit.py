"""``python -m experiments.cli.sensorfit --json FILE``: fit and check the UIUC build's sensor model on
the vendored recordings (calibration.sensorfit.run; docs/sensors.md)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from calibration.sensorfit import STATS, run


def main(argv: list[str] | None = None) -> int:
    """CLI: fit, check, print the held-out table and write the JSON."""
    ap = argparse.ArgumentParser(prog="python -m experiments.cli.sensorfit", description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, help="write the result here")
    args = ap.parse_args(argv)
    out = run()
    chk = out["statistics"]["check"]
    print(f"held-out rows {out['rows']['check']}: real / exact / fitted (shoulder, elbow, insertion)")
    for stat in STATS:
        cells = "  ".join("/".join(f"{chk[s][stat][k]:.4g}" for s in ("real", "exact", "uiuc-2015")) for k in range(3))
        print(f"{stat:20s} {cells}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
