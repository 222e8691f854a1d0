"""`sieve export [DATASET] --selection SEL [--out NEWROOT]`: keep only the selected episodes.

With ``--out``, writes a new LeRobot dataset holding only the episodes in SEL
(``selection.json`` from ``sieve select``, a JSON list, or a text file of indices),
renumbered from 0, with ``meta/sieve_export.json`` mapping new to original episode
indices. ``--format`` picks the LeRobot version: ``lerobot`` (the default) keeps the
source's (v2.x gives v2.1, v3.0 and RLDS give v3.0), ``lerobot-v3`` and ``lerobot-v2.1``
choose one. Video is copied without re-encoding where possible. Always prints the
``--dataset.episodes=[...]`` flag for training on the selection in place.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from sieve.cli._common import add_dataset_arg, dataset_path

if TYPE_CHECKING:
    from sieve.io.lerobot.export import ExportResult

__all__ = ["FORMATS", "register", "run"]

#: ``--format`` for a LeRobot dataset -> the version to write (None: the source's)
FORMATS: dict[str, str | None] = {"lerobot": None, "lerobot-v3": "v3.0", "lerobot-v2.1": "v2.1"}


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser(
        "export",
        help="write the selected episodes as a new LeRobot dataset",
        description=(
            "Write the episodes listed in --selection as a new LeRobot dataset in the source's"
            " format (v2.x -> v2.1, v3.0 -> v3.0; --format to choose), renumbered from 0"
            " (meta/sieve_export.json maps new to original indices). Video is copied as it is,"
            " re-encoded only for episodes that do not start on a keyframe. Metadata files"
            " SIEVE does not interpret (e.g. meta/modality.json) are carried over. Without"
            " --out, only prints the lerobot --dataset.episodes flag."
        ),
    )
    add_dataset_arg(p)
    p.add_argument(
        "--selection",
        required=True,
        type=Path,
        help="selection.json (uses selected_episodes), a JSON list, or a text file of indices",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="directory of the new dataset (--format rlds-ids: the ids file to write)",
    )
    p.add_argument(
        "--format",
        default="lerobot",
        choices=[*FORMATS, "rlds-ids"],
        help="lerobot (default): a LeRobot dataset in the source's version (v2.0 and v2.1 give"
        " v2.1, v3.0 and RLDS give v3.0); lerobot-v3 / lerobot-v2.1: that version;"
        " rlds-ids (RLDS datasets): a text file of the selected episodes' tfds ids and the"
        " snippet that filters a tfds pipeline",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace --out if it exists and SIEVE wrote it (a dataset holding only SIEVE's"
        " files, or an ids file)",
    )
    p.add_argument(
        "--reencode", action="store_true", help="decode and re-encode all video instead of copying"
    )
    p.add_argument(
        "--vcodec",
        default=None,
        help="encoder for re-encoded video (default libx264; e.g. libsvtav1)",
    )
    p.add_argument(
        "--skip-missing-video",
        action="store_true",
        help="leave out the selected episodes whose videos are missing or unreadable (listed"
        " in the summary and in meta/sieve_export.json) instead of stopping",
    )
    p.add_argument(
        "--no-video",
        action="store_true",
        help="export without cameras: the numeric data only (a LeRobot dataset with no video"
        " features)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="export even if the selection.json was made on another dataset (fingerprint differs)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sieve.io.dispatch import open_dataset
    from sieve.io.lerobot.export import (
        check_selection_dataset,
        export_subset,
        read_selection_file,
        training_episodes_arg,
    )
    from sieve.io.output_guard import check_dataset_output

    source = dataset_path(args.dataset, allow_download=args.allow_download)
    if args.format == "rlds-ids":
        return _run_rlds_ids(args, source)
    if args.out is not None:  # a symlink is followed: its target is what gets replaced
        args.out = check_dataset_output(
            args.out, inputs=[source], input_files=[args.selection], overwrite=args.overwrite
        )
    selection = read_selection_file(args.selection)
    episodes = sorted(set(selection.episodes))
    with open_dataset(source, split=args.split, fps=args.fps) as reader:
        check_selection_dataset(selection, reader, force=args.force)
        if args.out is not None:
            progress = None
            if not args.no_progress:
                from sieve.cli._term import progress_bar

                def progress(it):  # type: ignore[no-untyped-def]
                    return progress_bar(it, total=len(episodes), desc="export", unit="ep")

            result = export_subset(
                reader,
                episodes,
                args.out,
                overwrite=args.overwrite,
                reencode=args.reencode,
                vcodec=args.vcodec,
                progress=progress,
                skip_missing_video=args.skip_missing_video,
                no_video=args.no_video,
                version=FORMATS[args.format],
            )
            _print_result(result)
            episodes = result.original_episode_index  # less those left out
        else:
            # validate the indices against the dataset even when only printing
            missing = sorted(set(episodes) - set(reader.episode_indices.tolist()))
            if missing:
                from sieve.errors import EpisodeDataError

                raise EpisodeDataError(
                    f"selected episode(s) {missing[:10]} do not exist in {reader.root}"
                    f" ({reader.num_episodes} episodes)"
                )
    print(f"to train on the selection in place: {training_episodes_arg(episodes)}")
    return 0


def _print_result(result: ExportResult) -> None:
    """The summary of a written export."""
    videos = (
        "no videos (--no-video)"
        if result.dropped_cameras and result.videos_copied + len(result.videos_reencoded) == 0
        else f"videos: {result.videos_copied} copied, {len(result.videos_reencoded)} re-encoded"
    )
    print(
        f"wrote {result.num_episodes} episodes ({result.num_frames} frames) to {result.root}"
        f" as LeRobot {result.version}; {videos}"
    )
    for item in result.videos_reencoded:
        print(f"  re-encoded episode {item['episode']} {item['camera']}: {item['reason']}")
    if result.skipped_episodes:
        skipped = sorted({item["episode"] for item in result.skipped_episodes})
        print(
            f"  left out {len(skipped)} episode(s) whose videos cannot be read"
            f" (--skip-missing-video): {', '.join(str(e) for e in skipped)}"
        )
        for item in result.skipped_episodes[:10]:
            print(f"    episode {item['episode']} {item['camera']}: {item['reason']}")
    if result.dropped_features:
        print(f"  dropped non-numeric features: {', '.join(result.dropped_features)}")
    _print_carried(result)
    print("new -> original episode index: meta/sieve_export.json")


def _print_carried(result: ExportResult) -> None:
    """The summary lines of the source's files carried over (or left out)."""
    carried = result.carried
    if carried is None:
        return
    for label, paths in (
        ("copied as is", carried.copied_as_is),
        ("cut to the exported episodes", carried.subset_by_episode),
    ):
        if paths:
            shown = ", ".join(paths[:5]) + (f" and {len(paths) - 5} more" if len(paths) > 5 else "")
            print(f"  carried over, {label}: {shown}")
    for item in carried.not_copied[:10]:
        print(f"  not copied: {item['path']} ({item['reason']})")


#: What the first line of every ids file says: how ``--overwrite`` knows the file is SIEVE's.
IDS_SIGNATURE = b"episodes selected by sieve from"

TFDS_SNIPPET = """\
import tensorflow as tf
import tensorflow_datasets as tfds

ids = [l.strip() for l in open({ids!r}) if l.strip() and not l.startswith("#")]
keep = tf.lookup.StaticHashTable(
    tf.lookup.KeyValueTensorInitializer(ids, [True] * len(ids)), default_value=False
)
builder = tfds.builder_from_directory({root!r})
ds = builder.as_dataset(split={split!r}, read_config=tfds.ReadConfig(add_tfds_id=True))
ds = ds.filter(lambda episode: keep.lookup(episode["tfds_id"]))
"""


def _run_rlds_ids(args: argparse.Namespace, source: Path) -> int:
    """``--format rlds-ids``: the selected episodes' tfds ids, one a line, in reading order."""

    from sieve.errors import ConfigError, EpisodeDataError
    from sieve.io.atomic import write_text_atomic
    from sieve.io.dispatch import open_dataset
    from sieve.io.lerobot.export import check_selection_dataset, read_selection_file
    from sieve.io.output_guard import check_file_output

    if args.out is None:
        raise ConfigError("--format rlds-ids needs --out FILE (the ids file to write)")
    args.out = check_file_output(  # a symlink is followed: its target is replaced
        args.out,
        inputs=[source],
        input_files=[args.selection],
        overwrite=args.overwrite,
        signature=IDS_SIGNATURE,
    )
    selection = read_selection_file(args.selection)
    episodes = sorted(set(selection.episodes))
    with open_dataset(source, split=args.split, fps=args.fps) as reader:
        if reader.split is None:  # a format without splits has no tfds ids (LeRobot)
            raise ConfigError(
                f"--format rlds-ids is for RLDS / TFDS datasets; {source} is LeRobot"
                " (export it with the default --format lerobot)"
            )
        check_selection_dataset(selection, reader, force=args.force)
        missing = sorted(set(episodes) - set(reader.episode_indices.tolist()))
        if missing:
            raise EpisodeDataError(
                f"selected episode(s) {missing[:10]} do not exist in {reader.root}"
                f" ({reader.num_episodes} episodes)"
            )
        ids = [str(reader.tfds_id(e)) for e in episodes]
        root, split = str(reader.root), reader.split
    out = Path(args.out)
    snippet = TFDS_SNIPPET.format(ids=str(out), root=root, split=split)
    header = [
        f"# {len(ids)} {IDS_SIGNATURE.decode()} {root} (split {split}), as tfds ids",
        "# (ReadConfig(add_tfds_id=True)), in the order tfds reads them with",
        "# shuffle_files=False and interleave_cycle_length=1. Filter a tfds pipeline with:",
        *("#   " + line for line in snippet.splitlines()),
    ]
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, "\n".join([*header, *ids]) + "\n")
    print(f"wrote {len(ids)} tfds ids to {out}")
    print("filter a tfds pipeline with:\n" + snippet)
    return 0
