"""``sieve select A B C`` and ``sieve select --mixture mix.toml``: several datasets, one run.

Each dataset is selected by the same code as ``sieve select DATASET`` (the caller passes
that function in as ``run_one``), into its own run folder under ``--out``, with its own
options (gripper, fps, episodes, ...) and the episode count its share of the budget gives
(:func:`sieve.pipeline.mixture.split_budget`). So each folder is exactly what a separate
``sieve select DATASET --budget COUNT`` writes, caches included: a rerun reuses each
dataset's ``embeddings/``. Then ``mixture.json`` and the snippets go beside the folders
(:mod:`sieve.io.mixture_files`).

The top folder is a run folder of its own (``select-mixture`` in its marker), locked while
the run lasts; its ``mixture.json`` is removed before the first dataset is selected again
and written last, so it never describes folders of another run.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sieve.cli._common import dataset_path, open_restricted
from sieve.errors import ConfigError
from sieve.pipeline.mixture import (
    DATASET_SPLITS,
    Mixture,
    MixtureDataset,
    folder_names,
    load_mixture,
    split_budget,
)
from sieve.pipeline.variants import DEFAULT_METHOD

__all__ = ["MIXTURE_COMMAND", "add_mixture_args", "is_mixture", "run_mixture"]

#: The command a mixture's top folder records in its marker.
MIXTURE_COMMAND = "select-mixture"


def add_mixture_args(p: argparse.ArgumentParser) -> None:
    """``--mixture`` and ``--dataset-split`` (docs/mixtures.md)."""
    g = p.add_argument_group("several datasets (docs/mixtures.md)")
    g.add_argument(
        "--mixture",
        type=Path,
        default=None,
        metavar="TOML",
        help="select from the datasets this file lists, each with its own options (gripper,"
        " fps, episodes, exclude, floor, cap, keep_all); or give several DATASETs",
    )
    g.add_argument(
        "--dataset-split",
        choices=list(DATASET_SPLITS),
        default=None,
        help="how the budget is split over several datasets: proportional (default; each"
        " dataset its share by episode count, selected as a separate run with that count)",
    )


def is_mixture(args: argparse.Namespace) -> bool:
    """Whether this ``sieve select`` has several datasets; leaves ``args.dataset`` one
    string (or None) when it has not."""
    given = args.dataset
    if isinstance(given, list):
        if len(given) > 1 or getattr(args, "mixture", None) is not None:
            return True
        args.dataset = given[0] if given else None
    elif getattr(args, "mixture", None) is not None:
        return True
    if getattr(args, "dataset_split", None) is not None:
        raise ConfigError("--dataset-split is for several datasets (DATASETs or --mixture)")
    return False


def _mixture_of(args: argparse.Namespace) -> Mixture:
    given = args.dataset if isinstance(args.dataset, list) else [args.dataset]
    given = [g for g in given if g is not None]
    if args.mixture is not None:
        if given:
            raise ConfigError("give the datasets either as DATASETs or in --mixture, not both")
        mixture = load_mixture(args.mixture)
    else:
        mixture = Mixture(tuple(MixtureDataset(source=str(g)) for g in given))
    for flag, dest in (("--features", "features"), ("--segments", "segments")):
        if getattr(args, dest, None) is not None:
            raise ConfigError(f"{flag} is for one dataset; a mixture reads each dataset itself")
    for flag, dest in (("--episodes", "episodes"), ("--exclude-episodes", "exclude_episodes")):
        if getattr(args, dest, None) is not None:
            raise ConfigError(
                f"{flag} with several datasets is ambiguous; give each dataset's episodes in"
                " --mixture (episodes = ..., exclude = ...)"
            )
    return mixture


def _dataset_args(
    args: argparse.Namespace, ds: MixtureDataset, folder: str, path: Path
) -> argparse.Namespace:
    """The arguments of a separate ``sieve select`` of ``ds`` into ``--out/folder``."""
    from sieve.cli._common import check_numeric_options

    sub = copy.copy(args)
    sub.dataset = str(path)
    sub.out = Path(args.out) / folder
    sub.mixture = None
    sub.dataset_split = None
    for dest, value in ds.options.items():
        setattr(sub, dest, value)
    check_numeric_options(sub)
    return sub


def _pool(sub: argparse.Namespace) -> tuple[dict[int, int], dict[str, Any]]:
    """Episode -> frames of the dataset ``sub`` selects from (before ``--skip-bad``), and
    its ``repo_id`` and ``robot_type``."""
    counting = copy.copy(sub)
    counting.skip_bad = False
    reader = open_restricted(Path(sub.dataset), counting)
    try:
        lengths = {int(e): int(reader.episode_length(int(e))) for e in reader.episode_indices}
        about = {
            "repo_id": getattr(reader, "source_id", None),
            "robot_type": getattr(reader, "robot_type", None),
        }
    finally:
        close = getattr(reader, "close", None)
        if close is not None:
            close()
    if not lengths:
        raise ConfigError(f"{sub.dataset}: no episodes to select from")
    return lengths, about


def run_mixture(
    args: argparse.Namespace,
    *,
    run_one: Callable[[argparse.Namespace], int],
    check_one: Callable[[argparse.Namespace], object] | None = None,
) -> int:
    """Select every dataset of the mixture with ``run_one``, then write ``mixture.json``.

    ``check_one`` checks one dataset's arguments without writing anything; every dataset
    is checked with it before the run folder is made.
    """
    from sieve.io.mixture_files import MIXTURE_FILE, SNIPPET_FILES, mixture_doc, write_mixture
    from sieve.io.output_guard import (
        RESUMABLE,
        check_run_output,
        finish_run_dir,
        invalidate,
        prepare_run_dir,
    )
    from sieve.pipeline.config import parse_budget, resolve_budget

    mixture = _mixture_of(args)
    budget_text = args.budget if args.budget is not None else mixture.budget
    if budget_text is None:
        raise ConfigError("--budget is required (or budget = ... in the --mixture file)")
    budget = parse_budget(budget_text)
    split = args.dataset_split or mixture.dataset_split or "proportional"
    names = folder_names(mixture.datasets)
    paths = [dataset_path(ds.source, allow_download=args.allow_download) for ds in mixture.datasets]
    writes = [MIXTURE_FILE, *SNIPPET_FILES, *names]
    check_run_output(args.out, command=MIXTURE_COMMAND, inputs=paths, writes=writes)
    started = time.perf_counter()
    subs = [
        _dataset_args(args, ds, name, path)
        for ds, name, path in zip(mixture.datasets, names, paths, strict=True)
    ]
    if check_one is not None:
        for sub in subs:
            probe = copy.copy(sub)
            probe.budget = str(budget_text)
            check_one(probe)
    pools = [_pool(sub) for sub in subs]
    sizes = [len(lengths) for lengths, _ in pools]
    total = resolve_budget(budget, sum(sizes))
    counts = split_budget(
        sizes,
        total,
        floors=[ds.floor for ds in mixture.datasets],
        caps=[ds.cap for ds in mixture.datasets],
        keep_all=[ds.keep_all for ds in mixture.datasets],
    )
    run_dir = prepare_run_dir(args.out, MIXTURE_COMMAND, writes)
    invalidate(args.out, [MIXTURE_FILE])
    outcomes = []
    for i, (sub, ds, count) in enumerate(zip(subs, mixture.datasets, counts, strict=True)):
        _say(
            args, f"[{i + 1}/{len(subs)}] {names[i]}: {ds.source} ({count} of {sizes[i]} episodes)"
        )
        selected: list[int] = []
        if count > 0:
            sub.budget = "1.0" if ds.keep_all else str(count)
            run_one(sub)
            selected = _selected(sub.out)
        outcomes.append(_outcome(ds, names[i], paths[i], pools[i], selected, count))
    method = getattr(args, "method", None) or DEFAULT_METHOD
    doc = mixture_doc(
        outcomes, budget=budget, budget_episodes=total, dataset_split=split, method=method,
        seed=args.seed,
    )  # fmt: skip
    write_mixture(args.out, doc)
    finish_run_dir(run_dir, keep=RESUMABLE | set(names))
    _print_table(args, doc, time.perf_counter() - started)
    return 0


def _selected(folder: Path) -> list[int]:
    doc = json.loads((folder / "selection.json").read_text(encoding="utf-8"))
    return [int(e) for e in doc["selected_episodes"]]


def _outcome(
    ds: MixtureDataset,
    name: str,
    path: Path,
    pool: tuple[dict[int, int], dict[str, Any]],
    selected: Sequence[int],
    count: int,
) -> Any:
    from sieve.io.mixture_files import DatasetOutcome

    lengths, about = pool
    if count == 0:
        import logging

        logging.getLogger("sieve.cli").warning(
            "%s: its share of the budget rounds to 0 episodes; nothing selected from it"
            " (give it a floor in --mixture to keep some)",
            ds.source,
        )
    return DatasetOutcome(
        name=name,
        source=ds.source,
        path=str(Path(path).absolute()),
        repo_id=about["repo_id"],
        robot_type=about["robot_type"],
        lengths=lengths,
        selected=selected,
        budget_episodes=count,
        folder=name if count > 0 else None,
        keep_all=ds.keep_all,
        floor=ds.floor,
        cap=ds.cap,
    )


def _say(args: argparse.Namespace, line: str) -> None:
    if not args.no_progress:
        print(f"sieve select (mixture) {line}", file=sys.stderr, flush=True)


def _print_table(args: argparse.Namespace, doc: dict[str, Any], seconds: float) -> None:
    print(f"sieve select: wrote {Path(args.out) / 'mixture.json'}")
    rows = [("dataset", "episodes", "frames", "kept", "weight (frames)")]
    for r in doc["datasets"]:
        rows.append(
            (
                r["name"],
                f"{r['episodes_after']}/{r['episodes_before']}",
                f"{r['frames_after']}/{r['frames_before']}",
                f"{r['kept_share']:.1%}",
                f"{r['weight_by_frames']:.3f}",
            )
        )
    widths = [max(len(row[c]) for row in rows) for c in range(len(rows[0]))]
    for row in rows:
        print("  " + "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)))
    print(f"  total time  {seconds:.1f} s")
