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
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sieve.cli._common import dataset_path, open_restricted
from sieve.errors import ConfigError
from sieve.pipeline.mixture import (
    DATASET_SPLITS,
    DEFAULT_DATASET_FLOOR,
    PRIMITIVE_SPACES,
    Mixture,
    MixtureDataset,
    budget_shares,
    folder_names,
    guaranteed_counts,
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
        " dataset its share by episode count, selected as a separate run with that count)"
        " or exposure (each dataset a guaranteed part, the rest by the exposure objective"
        " across datasets)",
    )
    g.add_argument(
        "--dataset-floor",
        type=float,
        default=None,
        metavar="F",
        help=f"exposure split: each dataset keeps at least F x its proportional share"
        f" (default {DEFAULT_DATASET_FLOOR}; 1 is the proportional split)",
    )
    g.add_argument(
        "--primitives",
        dest="mixture_primitives",
        choices=list(PRIMITIVE_SPACES),
        default=None,
        help="exposure split: primitives per dataset, or shared over the datasets (one"
        " feature space); auto (default): shared for video/image features and for proprio"
        " with identical column layouts, else per dataset",
    )
    g.add_argument(
        "--jobs",
        type=int,
        default=None,
        metavar="N",
        help="proportional split: select up to N datasets at once, each in a process of"
        " its own (default 1; the same selections, up to N runs' memory at once)",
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
    for flag, dest in (
        ("--dataset-split", "dataset_split"),
        ("--dataset-floor", "dataset_floor"),
        ("--primitives", "mixture_primitives"),
        ("--jobs", "jobs"),
    ):
        if getattr(args, dest, None) is not None:
            raise ConfigError(f"{flag} is for several datasets (DATASETs or --mixture)")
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
    sub.dataset_floor = None
    sub.mixture_primitives = None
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
        about = {"repo_id": reader.source_id, "robot_type": reader.robot_type}
    finally:
        reader.close()
    if not lengths:
        raise ConfigError(f"{sub.dataset}: no episodes to select from")
    return lengths, about


@dataclass
class _MixturePlan:
    """A mixture run, every dataset checked; nothing written yet."""

    mixture: Mixture
    budget: float | int
    split: str
    names: list[str]
    paths: list[Path]
    subs: list[argparse.Namespace]
    writes: list[str]


def _plan_mixture(
    args: argparse.Namespace, check_one: Callable[[argparse.Namespace], object] | None
) -> _MixturePlan:
    from sieve.io.mixture_files import MIXTURE_FILE, SNIPPET_FILES
    from sieve.io.output_guard import check_run_output
    from sieve.pipeline.config import parse_budget
    from sieve.report.mixture import REPORT_FILE

    mixture = _mixture_of(args)
    budget_text = args.budget if args.budget is not None else mixture.budget
    if budget_text is None:
        raise ConfigError("--budget is required (or budget = ... in the --mixture file)")
    budget = parse_budget(budget_text)
    split = args.dataset_split or mixture.dataset_split or "proportional"
    if split != "exposure":
        for flag, dest in (
            ("--dataset-floor", "dataset_floor"),
            ("--primitives", "mixture_primitives"),
        ):
            if getattr(args, dest, None) is not None:
                raise ConfigError(f"{flag} is for --dataset-split exposure")
    jobs = getattr(args, "jobs", None)
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs is a number of processes, at least 1; got {jobs}")
    if split == "exposure" and jobs not in (None, 1):
        raise ConfigError(
            "--jobs is for --dataset-split proportional: the exposure split moves budget"
            " between the datasets, so it selects them in one process"
        )
    floor = getattr(args, "dataset_floor", None)
    if floor is not None and not 0.0 <= floor <= 1.0:
        raise ConfigError(
            f"--dataset-floor is a share of each dataset's count in [0, 1], got {floor}"
        )
    names = folder_names(mixture.datasets)
    paths = [dataset_path(ds.source, allow_download=args.allow_download) for ds in mixture.datasets]
    writes = [MIXTURE_FILE, *SNIPPET_FILES, REPORT_FILE, *names]
    check_run_output(args.out, command=MIXTURE_COMMAND, inputs=paths, writes=writes)
    subs = [
        _dataset_args(args, ds, name, path)
        for ds, name, path in zip(mixture.datasets, names, paths, strict=True)
    ]
    if check_one is not None:
        for sub in subs:
            probe = copy.copy(sub)
            probe.budget = str(budget_text)
            plan = check_one(probe)
            if split == "exposure" and getattr(plan, "config", True) is None:
                raise ConfigError(
                    f"--dataset-split exposure moves budget by SIEVE's structure; method"
                    f" {args.method!r} has none: use a SIEVE method (sieve-plus, sieve) or"
                    " --dataset-split proportional"
                )
    return _MixturePlan(mixture, budget, split, names, paths, subs, writes)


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
    from sieve.io.mixture_files import MIXTURE_FILE, mixture_doc, write_mixture
    from sieve.io.output_guard import RESUMABLE, finish_run_dir, invalidate, prepare_run_dir
    from sieve.pipeline.config import resolve_budget

    started = time.perf_counter()
    plan = _plan_mixture(args, check_one)
    datasets = plan.mixture.datasets
    pools = [_pool(sub) for sub in plan.subs]
    sizes = [len(lengths) for lengths, _ in pools]
    total = resolve_budget(plan.budget, sum(sizes))
    bounds: dict[str, Any] = {
        "floors": [ds.floor for ds in datasets],
        "caps": [ds.cap for ds in datasets],
        "keep_all": [ds.keep_all for ds in datasets],
    }
    counts = split_budget(sizes, total, **bounds)
    run_dir = prepare_run_dir(args.out, MIXTURE_COMMAND, plan.writes)
    invalidate(args.out, [MIXTURE_FILE])
    about: dict[str, Any] = {}
    if plan.split == "exposure":
        robots = [pool_about["robot_type"] for _, pool_about in pools]
        picked, about = _select_exposure(args, plan, sizes, total, counts, bounds, run_one, robots)
    else:
        picked = _select_proportional(args, plan, sizes, counts, run_one)
    outcomes = [
        _outcome(ds, plan.names[i], plan.paths[i], pools[i], chosen, count, extra)
        for i, (ds, (chosen, count, extra)) in enumerate(zip(datasets, picked, strict=True))
    ]
    method = getattr(args, "method", None) or DEFAULT_METHOD
    doc = mixture_doc(
        outcomes, budget=plan.budget, budget_episodes=total, dataset_split=plan.split,
        method=method, seed=args.seed, about=about,
    )  # fmt: skip
    write_mixture(args.out, doc)
    report = None
    if args.report:  # each dataset's own report was written by its run (run_one)
        from sieve.report.mixture import write_mixture_report

        report = write_mixture_report(args.out)
    finish_run_dir(run_dir, keep=RESUMABLE | set(plan.names))
    _print_table(args, doc, time.perf_counter() - started)
    if report is not None:
        print(f"  report  {report}")
    return 0


_Chosen = tuple[list[int], int, dict[str, Any]]


def _select_proportional(
    args: argparse.Namespace,
    plan: _MixturePlan,
    sizes: Sequence[int],
    counts: Sequence[int],
    run_one: Callable[[argparse.Namespace], int],
) -> list[_Chosen]:
    """Each dataset selected with its proportional count (``--jobs N``: up to N at once,
    :mod:`sieve.cli._mixture_jobs`; the same output, in the same order)."""
    for sub, ds, count in zip(plan.subs, plan.mixture.datasets, counts, strict=True):
        sub.budget = "1.0" if ds.keep_all else str(count)
    runs = [i for i, count in enumerate(counts) if count > 0]
    jobs = getattr(args, "jobs", None) or 1
    done: Iterator[tuple[int, str]] | None = None
    if jobs > 1 and len(runs) > 1:
        from sieve.cli._mixture_jobs import run_in_workers

        verbose = int(getattr(args, "verbose", 0) or 0)
        done = run_in_workers(run_one, [plan.subs[i] for i in runs], jobs, verbose)
    out: list[_Chosen] = []
    for i, (sub, ds, count) in enumerate(
        zip(plan.subs, plan.mixture.datasets, counts, strict=True)
    ):
        _say(
            args,
            f"[{i + 1}/{len(plan.subs)}] {plan.names[i]}: {ds.source} ({count} of {sizes[i]}"
            " episodes)",
        )
        selected: list[int] = []
        if count > 0:
            if done is None:
                run_one(sub)
            else:
                print(next(done)[1], end="")
            selected = _selected(sub.out)
        out.append((selected, count, {}))
    return out


def _select_exposure(
    args: argparse.Namespace,
    plan: _MixturePlan,
    sizes: Sequence[int],
    total: int,
    counts: Sequence[int],
    bounds: dict[str, Any],
    run_one: Callable[[argparse.Namespace], int],
    robots: Sequence[str | None],
) -> tuple[list[_Chosen], dict[str, Any]]:
    """Each dataset its guaranteed count, the rest by the exposure objective
    (:mod:`sieve.cli._mixture_exposure`); ``robots``: each dataset's robot type."""
    import math

    from sieve.cli._mixture_exposure import run_exposure
    from sieve.pipeline.reuse import reuse_structure

    mixture = plan.mixture
    floor = args.dataset_floor if args.dataset_floor is not None else mixture.dataset_floor
    floor = DEFAULT_DATASET_FLOOR if floor is None else float(floor)
    shares = budget_shares(sizes, total, **bounds)
    guaranteed = guaranteed_counts(
        shares, counts, total, dataset_floor=floor, floors=bounds["floors"],
        keep_all=bounds["keep_all"],
    )  # fmt: skip
    caps = [
        None if cap is None else max(count, math.floor(cap * total))
        for cap, count in zip(bounds["caps"], counts, strict=True)
    ]
    asked = args.mixture_primitives or mixture.primitives or "auto"
    with reuse_structure():  # the second run of a dataset reuses the first one's structure
        result = run_exposure(
            plan.subs, counts=counts, guaranteed=guaranteed, caps=caps,
            keep_all=bounds["keep_all"], total=total, asked_primitives=asked, seed=args.seed,
            run_one=run_one, say=lambda line: _say(args, line), robots=robots,
        )  # fmt: skip
    chosen = [
        (result.selected[i], result.counts[i],
         {"guaranteed_episodes": guaranteed[i], "proportional_episodes": int(counts[i])})
        for i in range(len(plan.subs))
    ]  # fmt: skip
    about = {
        "dataset_floor": floor,
        "primitives": result.primitives,
        "primitives_asked": asked,
        "primitives_reason": result.primitives_reason,
    }
    if result.coverage:
        about["coverage"] = result.coverage
    return chosen, about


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
    extra: dict[str, Any],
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
        extra=extra,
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
