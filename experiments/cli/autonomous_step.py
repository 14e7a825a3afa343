"""``python -m experiments.cli.autonomous_step``: the autonomous-mode step response of
twin.autonomous.step_response (a C step of 1 deg on J1 at 500 g on the uiuc-teleop path) as JSON
on stdout. (The committed results/autonomous_step.json names ``python -m twin.autonomous``, where
this main lived when it was made.)"""

from __future__ import annotations

import json

from twin.autonomous import step_response


def main() -> int:
    """Print ``step_response()`` as JSON."""
    print(json.dumps(step_response(), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
