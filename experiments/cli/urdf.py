"""``python -m experiments.cli.urdf [PATH]``: regenerate the URDF of the compiled model
(twin.urdf.write_urdf; default models/raven2.urdf)."""

from __future__ import annotations

import sys

from twin.urdf import URDF_PATH, write_urdf


def main(argv: list[str] | None = None) -> int:
    """Write the URDF to ``argv[0]`` (default models/raven2.urdf) and print its path."""
    args = sys.argv[1:] if argv is None else argv
    print(write_urdf(args[0] if args else URDF_PATH))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
