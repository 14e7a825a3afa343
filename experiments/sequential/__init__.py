"""Persistent attacks, the sequential (CUSUM) detector's operating points on clean hours, and the
adaptive attacker, in teleoperation and autonomous mode (``raven2-twin sequential``).

- ``config``: ``SequentialConfig`` and the content keys of the simulated stages.
- ``streams``: long continued runs of a session cut into the windows a monitor scores, with the
  physical tip displacement at every log row.
- ``evaluate``: ``run_sequential`` (returns a ``SequentialReport``) and the definitions of every reported key.
- ``record``: the typed report (``SequentialReport``: results apart from run metadata) and its parts.
- ``inputs``: the one reader of the campaign's report and clean-hours manifest.
"""

from experiments.sequential.config import SequentialConfig
from experiments.sequential.evaluate import run_sequential
from experiments.sequential.record import SequentialReport

__all__ = ["SequentialConfig", "SequentialReport", "run_sequential"]
