"""Where the shipped files live: the model files (``models/``), the vendored recordings (``data/``)
and the shipped detectors (``models/detectors/``), found through ``importlib.resources``.

``models`` and ``data`` are installed as top-level resource packages beside ``twin``, so the same
lookup finds the checkout's folders in an editable install and the installed copies in a wheel.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def resource_dir(package: str, *parts: str) -> Path:
    """The folder of resource package ``package`` (``models`` or ``data``), joined with ``parts``, as
    a file-system path (an installed wheel or a checkout; a zipped install is refused)."""
    root = files(package)
    path = Path(str(root)) if not isinstance(root, Path) else root
    if not path.is_dir():
        raise FileNotFoundError(f"resource package {package!r} is not a folder on disk ({root}); install the "
                                "raven2-twin wheel unzipped (pip does)")
    return path.joinpath(*parts)


def models_dir() -> Path:
    """``models/``: the MJCF, the URDF, the shipped parameters and detectors."""
    return resource_dir("models")


def data_dir() -> Path:
    """``data/uiuc_raven2_sim/``: the vendored real recordings (provenance in ``data/README.md``)."""
    return resource_dir("data", "uiuc_raven2_sim")


def shipped_detectors_dir() -> Path:
    """``models/detectors/``: the shipped window detectors and their thresholds."""
    return resource_dir("models", "detectors")
