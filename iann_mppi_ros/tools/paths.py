"""Where the package's data files live, in a source checkout and in a colcon install."""

from __future__ import annotations

from pathlib import Path

_SOURCE_ROOT = Path(__file__).resolve().parents[2]


def default_params(name: str) -> Path:
    """``params/<name>`` of the source tree, else of the installed ``share/iann_mppi_ros``."""
    candidate = _SOURCE_ROOT / "params" / name
    if candidate.exists():
        return candidate
    try:
        from ament_index_python.packages import get_package_share_directory

        installed = Path(get_package_share_directory("iann_mppi_ros")) / "params" / name
        if installed.exists():
            return installed
    except Exception:  # noqa: BLE001 - not in an ament install: fall through to the error
        pass
    raise FileNotFoundError(f"params file '{name}' not found in {candidate.parent}")
