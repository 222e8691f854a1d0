"""Open any dataset SIEVE reads: one dispatcher above the LeRobot and RLDS readers.

:func:`open_dataset` takes a LeRobot dataset (the directory holding ``meta/``, v2.0, v2.1
or v3.0) or an RLDS / TFDS builder directory and returns its reader. Both readers have the
same interface (:class:`sieve.io.protocol.DatasetReader`); the RLDS one needs ``split``
and ``fps``, which a LeRobot dataset records itself.
"""

from __future__ import annotations

import os
from pathlib import Path

from sieve.errors import DatasetFormatError
from sieve.io.lerobot.reader import open_lerobot
from sieve.io.protocol import DatasetReader
from sieve.io.rlds.reader import is_rlds_dir, open_rlds

__all__ = ["open_dataset"]


def open_dataset(
    root: str | os.PathLike[str], *, split: str | None = None, fps: float | None = None
) -> DatasetReader:
    """Open the dataset at ``root``: a LeRobot dataset (the directory holding ``meta/``) or
    an RLDS / TFDS builder directory (:func:`sieve.io.rlds.reader.open_rlds`, which takes
    ``split``, default ``train``, and ``fps``)."""
    if not (Path(root) / "meta").is_dir() and is_rlds_dir(root):
        return open_rlds(root, split=split, fps=fps)
    if (split is not None and split != "train") or fps is not None:
        flag = "--fps" if fps is not None else "--split"
        raise DatasetFormatError(f"{root}: {flag} is for RLDS / TFDS datasets, not LeRobot")
    return open_lerobot(root)
