"""`sieve select`: choose the episodes to keep and write the selection.

::

    sieve select DATASET --budget 0.5 --out DIR [--encoder proprio] [--seed 0] [--method sieve]
    sieve select --features SEGMENTS.parquet --budget 0.5 --out DIR

DIR gets ``selection.json``, ``timings.json``, ``episodes.parquet`` and ``segments.parquet``
(see :mod:`sieve.io.selection_files`), written atomically; ``--report`` adds ``report.html``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sieve.cli._columns import add_column_args, column_options
from sieve.cli._common import (
    add_dataset_arg,
    add_encoder_args,
    add_episode_args,
    add_segmentation_args,
    encoder_options,
    open_restricted,
    segmentation_config,
    write_skipped,
)
from sieve.cli._common import dataset_path as resolve_dataset
from sieve.cli._declared import add_declared, selection_flags
from sieve.cli._mixture import add_mixture_args, is_mixture, run_mixture
from sieve.errors import ConfigError
from sieve.pipeline.limits import check_range
from sieve.pipeline.variants import (
    DEFAULT_METHOD,
    METHODS,
    OPTION_FLAGS,
    VARIANTS,
    as_flags,
)
from sieve.stages.configs import STAGE_CONFIGS, PrimitiveConfig
from sieve.stages.params import declared

if TYPE_CHECKING:
    from sieve.pipeline.config import SelectConfig

if TYPE_CHECKING:
    from sieve.io.protocol import DatasetReader

__all__ = ["register", "run"]


def _k_range(text: str) -> tuple[int, int]:
    try:
        lo, hi = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--k-range must be MIN:MAX with integers, e.g. 2:40; got {text!r}"
        ) from None
    return lo, hi


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "select",
        help="select the episodes to keep (SIEVE or a baseline); write selection.json",
        usage="sieve select [DATASET ...] --budget B --out DIR [--method NAME | --preset P]"
        " [options]",
        description="Select a budget of episodes; write selection.json, episodes.parquet and"
        " segments.parquet to --out.",
    )
    _add_input_args(p)
    _add_option_args(p)
    _add_dataset_input_args(p.add_argument_group("dataset input: segmentation and encoding"))
    _add_output_args(p)
    add_mixture_args(p)
    _shorten_help(p)
    p.set_defaults(func=run)


#: ``sieve select --help`` in one line per flag (flag -> (help, metavar or None)); the
#: long explanations are in docs/selection.md and the pages it links.
_SHORT_HELP: dict[str, tuple[str, str | None]] = {
    "dataset": (
        "LeRobot folder, RLDS builder folder or hub repo id (default: the demo"
        " dataset); several: a mixture",
        None,
    ),
    "--split": ("RLDS: the split of the episodes (default train)", None),
    "--fps": ("RLDS: the control rate (default: known, else 10)", None),
    "--allow-download": ("allow downloads (repo ids, checkpoints)", None),
    "--features": ("segment features from `sieve embed`", None),
    "--budget": ("a fraction (0.5, 1.0) or a count (200)", None),
    "--out": ("output directory", "DIR"),
    "--method-opt": ("an option by its key (repeatable)", None),
    "--k-range": ("K search range (docs/primitives.md)", None),
    "--encoder": ("segment encoder: proprio (default), vjepa2, image", None),
    "--encoder-path": ("a video encoder's checkpoint", None),
    "--camera": ("a video encoder's camera (default: first)", None),
    "--device": ("auto (default), cpu or cuda", "NAME"),
    "--precision": ("auto (default), fp32 or bf16", "NAME"),
    "--proprio-features": ("proprio encoder: auto (default), pose or motion", "NAME"),
    "--encoder-batch-size": ("clips per model forward (video encoders)", None),
    "--state": ("the state column (default: detected)", None),
    "--action": ("the action column (default: detected)", None),
    "--segments": ("segments.parquet from `sieve segment`", None),
    "--skip-bad": ("leave out unusable episodes (DIR/skipped.json)", None),
    "--episodes": ("only these episodes: 0-99,250 or @file", None),
    "--exclude-episodes": ("leave these episodes out: 17,40-42 or @file", "LIST"),
    "--read-workers": ("threads reading ahead (default: cores, at most 4)", None),
    "--force": ("use --features of another fingerprint", None),
    "--report": ("also write DIR/report.html", None),
    "--no-cache": ("no feature cache in DIR/embeddings/", None),
    "--no-progress": ("no progress bars or stage lines", None),
    "--mixture": ("a mix.toml of datasets (docs/mixtures.md)", None),
    "--dataset-split": ("budget split: proportional (default) or exposure", "NAME"),
    "--dataset-floor": ("exposure split: each dataset's guaranteed share", None),
    "--primitives": ("exposure split: auto, per-dataset or shared", "NAME"),
}


def _shorten_help(p: argparse.ArgumentParser) -> None:
    """One line of help per flag (:data:`_SHORT_HELP`), so that ``--help`` fits on two
    screens; the same flags keep their long help in the other subcommands."""
    for action in p._actions:
        key = action.option_strings[0] if action.option_strings else action.dest
        if key in _SHORT_HELP and action.help is not argparse.SUPPRESS:
            action.help, metavar = _SHORT_HELP[key]
            if metavar is not None:
                action.metavar = metavar


def _add_input_args(p: argparse.ArgumentParser) -> None:
    """What to select from, how much, with which method and seed, and where to write."""
    add_dataset_arg(p, note=" (unless --features)", several=True)
    p.add_argument(
        "--features",
        type=Path,
        default=None,
        metavar="PARQUET",
        help="segment features: one row per segment with episode_index, segment_index, "
        "feature (list of float); skips segmentation and encoding",
    )
    p.add_argument(
        "--budget",
        default=None,
        help="episodes to keep: a fraction in (0, 1] with a decimal point (0.5; 1.0 keeps"
        " all) or a whole count (200); 1 is a count: one episode (required, except when"
        " the --mixture file gives it)",
    )
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument(
        "--method",
        default=None,
        metavar="NAME",
        help="sieve-plus (default), sieve (the paper's), random, deminf, scizor",
    )
    p.add_argument(
        "--preset",
        default=None,
        metavar="PATH|NAME",
        help="SIEVE options from a TOML file or a shipped preset",
    )
    p.add_argument(
        "--method-opt",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="an option by its key: a baseline's, or a SIEVE option by its options= key (VALUE"
        " parsed as JSON when it can be); repeatable",
    )


def _add_option_args(p: argparse.ArgumentParser) -> None:
    """The selection's options: every flag read from its field's declaration in the stage
    configs (sieve.stages.configs), in its --help group; ``--k-range`` (two fields) by hand.
    The segmentation's flags come with the dataset input (add_segmentation_args)."""
    groups: dict[str, Any] = {
        "input": p,
        "primitives": p.add_argument_group("primitives (K search and clustering)"),
        "ablation": p.add_argument_group("allocation and within-bucket choice (ablations)"),
        "plus": p.add_argument_group("beyond the paper (SIEVE+ options, docs/sieve_plus.md)"),
    }
    groups["primitives"].add_argument(
        "--k-range",
        type=_k_range,
        default=None,
        metavar="MIN:MAX",
        help="K search range, searched with the exhaustive grid",
    )
    for d in selection_flags():
        if d.param.group in groups:
            add_declared(groups[d.param.group], d)


def _add_dataset_input_args(e: Any) -> None:
    """Segmentation, encoding and episode restrictions (a DATASET run)."""
    add_encoder_args(e)
    add_column_args(e)
    e.add_argument(
        "--segments",
        type=Path,
        default=None,
        metavar="PATH",
        help="use this segments.parquet (from `sieve segment`) instead of segmenting",
    )
    add_segmentation_args(e)
    add_episode_args(e)
    e.add_argument(
        "--force",
        action="store_true",
        help="use --features even if they record another dataset's fingerprint than DATASET's",
    )


def _add_output_args(p: argparse.ArgumentParser) -> None:
    """The report, the embedding cache and progress output."""
    p.add_argument("--report", action="store_true", help="also write DIR/report.html")
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="do not keep segment features in DIR/embeddings/ (by default a rerun reuses"
        " them and an interrupted run resumes the encoding)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars / stage lines")


def _progress(args: argparse.Namespace) -> Any:
    if args.no_progress:
        return None
    from sieve.cli._term import progress_bar

    def factory(*, desc: str, total: int, unit: str = "it") -> Any:
        return progress_bar(desc=desc, total=total, unit=unit, leave=False, dynamic_ncols=True)

    return factory


def _stage_printer(args: argparse.Namespace) -> Any:
    if args.no_progress:
        return None
    t0 = time.perf_counter()

    def on_stage(name: str) -> None:
        print(f"[{time.perf_counter() - t0:7.1f}s] {name}", file=sys.stderr, flush=True)

    return on_stage


def _select_config(args: argparse.Namespace, extra: dict[str, Any] | None = None) -> SelectConfig:
    """The SelectConfig the flags describe (a flag not given: its field's default), with
    ``extra``: the options without a flag that ``--method-opt`` gives."""
    from sieve.pipeline.config import SelectConfig

    options: dict[str, Any] = {
        d.key: getattr(args, d.key)
        for d in selection_flags()
        if getattr(args, d.key, None) is not None
    }
    options["encoder"] = args.encoder
    options.update(extra or {})
    if args.k_range is not None:
        if extra and {"k_min", "k_max"} & set(extra):
            raise ConfigError("--k-range and --method-opt k_min / k_max both set the K range")
        if args.k is not None:
            raise ConfigError("--k fixes K; it cannot be combined with --k-range")
        ranges = {d.name: d.param.interval for d in declared(PrimitiveConfig)}
        for name, part, value in zip(("k_min", "k_max"), ("MIN", "MAX"), args.k_range, strict=True):
            interval = ranges[name]
            if interval is not None:
                check_range(f"--k-range {part}", value, interval)
        options["k_min"], options["k_max"] = args.k_range
    return SelectConfig.from_options(**options)


#: option key -> its flag (the options a variant may fix)
_FIXABLE_FLAGS: dict[str, str] = {option.key: str(option.param.flag) for option in OPTION_FLAGS}


def _explicit_options(args: argparse.Namespace) -> dict[str, Any]:
    """The options a variant may fix, with the value given on the command line (None: the
    flag was not given)."""
    return {option.key: getattr(args, option.key) for option in OPTION_FLAGS}


def _apply_variant(
    args: argparse.Namespace, config: SelectConfig, fixed: dict[str, Any], what: str | None = None
) -> SelectConfig:
    """``config`` with the options that ``--method`` or ``--preset`` (``what``) fixes; a flag
    that says otherwise is an error, never silently replaced."""
    what = what or f"--method {args.method}"
    given = _explicit_options(args)
    for name, value in fixed.items():
        if given.get(name) is not None and given[name] != value:
            flag = _FIXABLE_FLAGS[name]
            raise ConfigError(
                f"{what} sets {flag} to {value!r}, but {flag} {given[name]!r} was given;"
                f" drop {flag}, or use --method sieve with the flags you want"
            )
    return config.with_options(**fixed)


def _sieve_method_options(args: argparse.Namespace) -> dict[str, Any]:
    """``--method-opt KEY=VALUE`` of a SIEVE method: the keys of ``options=`` (the stage
    configs' declarations). An option that has a flag is set as that flag would set it (so
    ``--method`` and ``--preset`` treat it alike; the flag given with another value is an
    error); the options without a flag are returned."""
    from sieve.pipeline.config import option_keys

    given = _method_options(args.method_opt)
    unknown = sorted(set(given) - set(option_keys()))
    if unknown:
        raise ConfigError(
            f"--method-opt: unknown SIEVE option(s) {unknown}; known: {option_keys()}"
        )
    kinds = {d.key: d.param.kind for cls in STAGE_CONFIGS.values() for d in declared(cls)}
    flags = {d.key: d for d in selection_flags()}
    rest: dict[str, Any] = {}
    for key, value in given.items():
        if kinds.get(key) == "float" and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)  # as the flag reads it: 1 -> 1.0
        d = flags.get(key)
        if d is None:
            rest[key] = value
            continue
        current = getattr(args, key)
        if current != (None if d.param.variant else d.default) and current != value:
            raise ConfigError(f"--method-opt {key}={value} and {d.param.flag} {current} differ")
        setattr(args, key, value)
    return rest


def _encoder_options(args: argparse.Namespace) -> dict[str, Any]:
    return {**encoder_options(args), **column_options(args)}


def _method_options(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--method-opt must be KEY=VALUE, got {item!r}")
        try:
            out[key.replace("-", "_")] = json.loads(value)
        except json.JSONDecodeError:
            out[key.replace("-", "_")] = value
    return out


def _baseline_options(args: argparse.Namespace) -> dict[str, Any]:
    """``--method-opt`` of a baseline, with ``--state`` / ``--action`` as the state and
    action columns of the baselines that read them (scizor, deminf)."""
    options = _method_options(args.method_opt)
    for flag, key in (("state", "state_key"), ("action", "action_key")):
        value = getattr(args, flag, None)
        if value is None:
            continue
        if args.method not in ("scizor", "deminf"):
            raise ConfigError(f"--method {args.method} does not read --{flag}")
        if options.get(key, value) != value:
            raise ConfigError(f"--{flag} {value!r} and --method-opt {key}={options[key]!r} differ")
        options[key] = value
    return options


def _load_features(
    args: argparse.Namespace, reader: DatasetReader | None, on_stage: Any, *, stream: bool = False
) -> Any:
    """``--features``, checked against DATASET when one is given (or cut to --episodes).

    ``stream``: open them for block-wise reading (SIEVE's PCA) instead of loading every
    vector (the baselines that use features).
    """
    from sieve.features.stream import StreamedFeatures
    from sieve.features.table import SegmentFeatures
    from sieve.io.input_checks import check_features_match_dataset, kept_episodes

    if on_stage is not None:
        on_stage("load_features")
    if stream:
        features: Any = StreamedFeatures.from_parquet(args.features)
    else:
        features = SegmentFeatures.from_parquet(args.features)
    if reader is not None:
        return check_features_match_dataset(
            features, reader, source=args.features, force=args.force
        )
    if args.episodes is not None or args.exclude_episodes is not None:
        keep = kept_episodes(
            features.episodes.tolist(),
            episodes=args.episodes,
            exclude=args.exclude_episodes,
            source=f"--features {args.features}",
        )
        features = features.subset(keep)
    return features


def _print_summary(rows: list[tuple[str, str]], timings: dict[str, float]) -> None:
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f"  {key:<{width}}  {value}")
    stages = [(k, v) for k, v in timings.items() if "." not in k]
    if stages:
        print("  " + "  ".join(f"{k} {v:.1f}s" for k, v in stages))


def run(args: argparse.Namespace) -> int:
    """One dataset (or --features), or several: one run each (sieve.cli._mixture)."""
    _method_of(args)
    if is_mixture(args):
        return run_mixture(args, run_one=_run_one, check_one=_plan)
    return _run_one(args)


@dataclass
class _Plan:
    """What a ``sieve select`` run will do, every argument checked; nothing is written yet."""

    budget: float | int
    source: Path | None
    segmentation: Any
    config: SelectConfig | None = None
    """The SelectConfig of a SIEVE method (None: a baseline)."""
    options: dict[str, Any] = field(default_factory=dict)
    """A baseline's options (``--method-opt``, ``--state``, ``--action``)."""


def _method_of(args: argparse.Namespace) -> str:
    """The ``--method`` asked for (``sieve-plus`` when none is given; ``sieve`` under a
    ``--preset``), checked."""
    if getattr(args, "preset", None) is not None:
        if args.method not in (None, "sieve"):
            raise ConfigError(
                f"--preset sets options of the paper's method; drop --method {args.method}"
            )
        args.method = "sieve"
    if args.method is None:
        args.method = DEFAULT_METHOD
    if args.method in VARIANTS and args.method not in METHODS:
        raise ConfigError(
            f"--method {args.method} is a preset now: --preset {args.method} (the same as"
            f" --method sieve {as_flags(VARIANTS[args.method].options)})"
        )
    if args.method not in METHODS:
        raise ConfigError(f"unknown method {args.method!r}; --method takes {', '.join(METHODS)}")
    return str(args.method)


def _plan(args: argparse.Namespace) -> _Plan:
    """Check every argument that does not need the dataset, before any folder is made."""
    from sieve.methods.base import make_method
    from sieve.pipeline.run import parse_budget

    if args.budget is None:
        raise ConfigError("--budget is required: a fraction such as 0.5, or a count")
    budget = parse_budget(args.budget)
    method = _method_of(args)
    if args.features is not None and args.segments is not None and args.dataset is None:
        raise ConfigError("--segments needs a DATASET (frame spans refer to it)")
    source = (
        None
        if args.features is not None and args.dataset is None
        else resolve_dataset(args.dataset, allow_download=args.allow_download)
    )
    plan = _Plan(budget, source, segmentation_config(args))
    if method not in VARIANTS:
        plan.options = _baseline_options(args)
        make_method(method, **plan.options)  # refuses an unknown option now
        return plan
    if args.preset is not None:
        from sieve.pipeline.presets import load_preset

        what = f"--preset {args.preset}"
        fixed = load_preset(args.preset).options
    else:
        what = f"--method {method}"
        fixed = VARIANTS[method].options
    config = _apply_variant(args, _select_config(args, _sieve_method_options(args)), fixed, what)
    if config.method_name != method and fixed and args.preset is None:
        raise ConfigError(
            f"--method {method} conflicts with the ablation flags given (they describe "
            f"{config.method_name}); the paper's ablations go with --method sieve"
        )
    if source is None and (config.quality.cutoff > 0 or config.scope.task_scope):
        raise ConfigError(
            f"{what} reads each episode's actions and task (--quality, --task-scope): give the"
            " DATASET with --features, or --method sieve alone for the features alone"
        )
    if args.features is None:
        config = config.with_options(encoder_options=_encoder_options(args))
    plan.config = config
    return plan


def _run_one(args: argparse.Namespace) -> int:
    from sieve.cli._common import SKIPPED_FILE
    from sieve.io.output_guard import check_run_output, finish_run_dir, prepare_run_dir
    from sieve.io.selection_files import EPISODES_FILE, SEGMENTS_FILE, SELECTION_FILE, TIMINGS_FILE

    plan = _plan(args)
    if isinstance(plan.budget, int) and plan.budget == 1:
        logging.getLogger("sieve").warning(
            "--budget 1 is a count: keeping 1 episode; write --budget 1.0 to keep every episode"
        )
    writes = [
        SELECTION_FILE,
        EPISODES_FILE,
        SEGMENTS_FILE,
        TIMINGS_FILE,
        SKIPPED_FILE,
        "report.html",
        "embeddings",
    ]
    check_run_output(
        args.out,
        command="select",
        inputs=[plan.source],
        input_files=[args.features, args.segments],
        writes=writes,
    )
    run_dir = prepare_run_dir(args.out, "select", writes)
    progress = _progress(args)
    on_stage = _stage_printer(args)
    started = time.perf_counter()
    if plan.config is not None:
        out, dataset_path, rows, timings = _run_sieve(
            args, plan, progress, on_stage, run_dir.previous
        )
    else:
        out, dataset_path, rows, timings = _run_baseline(
            args, plan, progress, on_stage, run_dir.previous
        )

    if args.report:
        try:
            from sieve.report import write_report
        except ImportError as exc:
            raise ConfigError(
                f"--report needs the report module, which could not be imported ({exc}); "
                "pip install 'sieve-vla[report]'"
            ) from exc
        if on_stage is not None:
            on_stage("report")
        report = write_report(out, dataset=dataset_path)
        rows.append(("report", str(report)))
    finish_run_dir(run_dir)
    rows.append(("total time", f"{time.perf_counter() - started:.1f} s"))
    print(f"sieve select: wrote {out / 'selection.json'}")
    _print_summary(rows, timings)
    return 0


def _write_run(
    selection: Any, out: Path, reader: DatasetReader | None, replaces: Iterable[str]
) -> None:
    """The selection's files and ``skipped.json``, staged and moved in together; the
    previous run's files (``replaces``) are removed first (:func:`commit_staged`)."""
    from sieve.io.atomic import remove_tree
    from sieve.io.selection_files import commit_staged, stage_dir

    staged = stage_dir(out)
    try:
        selection.write(staged)
        if reader is not None:
            write_skipped(staged, reader)
        commit_staged(out, staged, replaces)
    finally:
        remove_tree(staged)


def _run_sieve(
    args: argparse.Namespace,
    plan: _Plan,
    progress: Any,
    on_stage: Any,
    replaces: Iterable[str] = (),
) -> tuple[Path, Path | None, list[tuple[str, str]], dict[str, float]]:
    from sieve.methods.select import select

    dataset_path: Path | None = None
    reader = segments = features = None
    if args.features is None or args.dataset is not None:
        dataset_path = resolve_dataset(args.dataset, allow_download=args.allow_download)
        reader = open_restricted(dataset_path, args, progress=progress)
        if args.segments is not None:
            from sieve.stages.segmentation import read_segments

            segments = read_segments(args.segments, reader=reader)
    if args.features is not None:
        features = _load_features(args, reader, on_stage, stream=True)
    selection = select(
        reader,
        plan.budget,
        method=args.method,
        config=plan.config,
        features=features,
        segments=segments,
        segmentation=plan.segmentation,
        embedding_cache=None if args.no_cache or features is not None else args.out,
        progress=progress,
        on_stage=on_stage,
    )
    if on_stage is not None:
        on_stage("write")
    _write_run(selection, Path(args.out), reader, replaces)
    return Path(args.out), dataset_path, selection.rows, selection.timings


def _run_baseline(
    args: argparse.Namespace,
    plan: _Plan,
    progress: Any,
    on_stage: Any,
    replaces: Iterable[str] = (),
) -> tuple[Path, Path | None, list[tuple[str, str]], dict[str, float]]:
    from sieve.methods.select import select

    reader = segments = features = None
    dataset_path: Path | None = None
    if args.dataset is not None or args.features is None:
        dataset_path = resolve_dataset(args.dataset, allow_download=args.allow_download)
        reader = open_restricted(dataset_path, args, progress=progress)
    load_seconds = None
    if args.features is not None:
        t0 = time.perf_counter()
        features = _load_features(args, reader, on_stage)
        load_seconds = time.perf_counter() - t0
    if reader is not None and args.segments is not None:
        from sieve.stages.segmentation import read_segments

        if on_stage is not None:
            on_stage("segmentation")
        segments = read_segments(args.segments, reader=reader)
    selection = select(
        reader,
        plan.budget,
        method=args.method,
        seed=args.seed,
        options=plan.options,
        features=features,
        segments=segments,
        segmentation=plan.segmentation,
        progress=progress,
        on_stage=on_stage,
    )
    if load_seconds is not None:
        selection.timings["load_features"] = load_seconds
    _write_run(selection, Path(args.out), reader, replaces)
    return Path(args.out), dataset_path, selection.rows, selection.timings
