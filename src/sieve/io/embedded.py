"""Datasets that ship with SIEVE.

``metaworld_mini`` is a small LeRobot v3.0 dataset made by ``sieve generate metaworld``
(``scripts/make_embedded_dataset.sh`` rebuilds it byte for byte from its seed): 60
Meta-World demonstrations over 5 grasp/release tasks with a mixed quality, 64 px video.
It is what ``make demo`` and the commands run on when no dataset is given. Its hidden
quality labels are at :func:`default_labels_path` (evaluation only).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from sieve.errors import DatasetFormatError

__all__ = ["DEFAULT_DATASET", "default_dataset_path", "default_labels_path"]

DEFAULT_DATASET = "metaworld_mini"
_LABELS = "meta/sieve_labels.parquet"  # same as sieve.sim.generate.LABELS_PATH (no sim import)


def _data_dir(name: str) -> Path:
    ref = resources.files("sieve").joinpath("_data", name)
    path = Path(str(ref))
    if not (path / "meta" / "info.json").is_file():
        raise DatasetFormatError(
            f"the embedded dataset {name!r} is missing at {path}: reinstall sieve-vla from a "
            "source tree that has it (unzipped), or rebuild it with "
            "scripts/make_embedded_dataset.sh"
        )
    return path


def default_dataset_path() -> Path:
    """Directory of the embedded Meta-World demo dataset (a LeRobot v3.0 root)."""
    return _data_dir(DEFAULT_DATASET)


def default_labels_path() -> Path:
    """The embedded dataset's hidden-label sidecar (``meta/sieve_labels.parquet``)."""
    return default_dataset_path() / _LABELS
