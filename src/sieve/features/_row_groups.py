"""The row groups of features parquet files: where they sit, and a sample of them.

:class:`~sieve.features.stream.StreamedFeatures` reads its vectors a row group at a time,
in storage order, from the groups :func:`list_row_groups` lists (each file's footer
parsed once). :func:`spread_sample` draws whole row groups for a PCA fitted on a sample,
so that the fit reads only the rows it uses (see
:func:`sieve.stages.reduction.reduce_features`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

__all__ = ["MIN_SAMPLE_GROUPS", "RowGroup", "list_row_groups", "spread_sample"]

#: A fit sample of whole row groups must draw at least this many of them; with fewer, a
#: group is too large a share of the sample and the sample is drawn row by row instead.
MIN_SAMPLE_GROUPS = 64


@dataclass(frozen=True, slots=True)
class RowGroup:
    """One row group of one file, and where its rows sit among all stored rows."""

    path: Path
    metadata: pq.FileMetaData  # the file's footer, parsed once and shared
    index: int  # the group's number within its file
    first_row: int  # stored row (counted over all files, in order) of its first row
    rows: int


def list_row_groups(
    files: Sequence[Path], footers: Sequence[pq.FileMetaData] | None = None
) -> list[RowGroup]:
    """Every row group of ``files``, in storage order (files as given, groups in file
    order). ``footers``: the files' parsed footers, when already at hand. Raises what
    pyarrow raises for a file that cannot be opened."""
    out: list[RowGroup] = []
    row = 0
    for k, path in enumerate(files):
        meta = pq.ParquetFile(path).metadata if footers is None else footers[k]
        for g in range(meta.num_row_groups):
            info = meta.row_group(g)
            out.append(RowGroup(path, meta, g, row, info.num_rows))
            row += info.num_rows
    return out


def spread_sample(
    group_rows: np.ndarray, target_rows: int, seed: int, min_groups: int | None = None
) -> np.ndarray | None:
    """Groups (indices into ``group_rows``, the rows each group contributes) drawn so
    that they hold about ``target_rows`` rows, spread over the storage order.

    The groups that hold rows are cut into consecutive strata of (nearly) equal group
    counts, one stratum per draw, and one group is drawn uniformly (seeded) from each.
    Every row therefore has (nearly) the same chance to be in the sample, and every
    stretch of the file contributes, whatever order the rows were written in.
    None when the sample would need fewer than ``min_groups`` groups (default
    :data:`MIN_SAMPLE_GROUPS`) or all of them: then whole groups are too coarse a unit.
    """
    min_groups = MIN_SAMPLE_GROUPS if min_groups is None else min_groups
    rows = np.asarray(group_rows, dtype=np.int64)
    holding = np.flatnonzero(rows > 0)
    total = int(rows.sum())
    if holding.size == 0 or target_rows >= total:
        return None
    draws = round(target_rows * holding.size / total)
    if draws < min_groups or draws >= holding.size:
        return None
    rng = np.random.default_rng([seed, total, target_rows, 0x96])
    strata = np.array_split(holding, draws)
    picked = np.array([s[rng.integers(s.size)] for s in strata], dtype=np.int64)
    return picked
