"""Persistent attacks, the sequential (CUSUM) detector's operating points on clean hours, and the
adaptive attacker, in teleoperation and autonomous mode (``raven2-twin sequential``).

- ``streams``: long continued runs of a session cut into the windows a monitor scores, with the
  physical tip displacement at every log row.
- ``evaluate``: ``SequentialConfig``, ``run_sequential`` and the definitions of every reported key.
"""

from experiments.sequential.evaluate import SequentialConfig, run_sequential

__all__ = ["SequentialConfig", "run_sequential"]
