"""On-disk layout of LeRobot datasets: every path template and column name in one place.

LeRobot has shipped two generations of its format (looked up in huggingface/lerobot,
``src/lerobot/datasets/utils.py`` at v0.3.3 for v2.x and v0.6.1 for v3.0):

v2.0 / v2.1 (one parquet and one mp4 per episode)::

    meta/info.json            codebase_version, fps, features, data_path, video_path, chunks_size
    meta/episodes.jsonl       {"episode_index", "tasks": [str], "length"} per line
    meta/tasks.jsonl          {"task_index", "task"} per line
    meta/stats.json           v2.0: dataset-wide stats
    meta/episodes_stats.jsonl v2.1: {"episode_index", "stats": {...}} per line
    data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet
    videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4

with ``episode_chunk = episode_index // chunks_size``.

v3.0 (many episodes per file)::

    meta/info.json
    meta/tasks.parquet        column task_index, index (pandas) = task string
    meta/stats.json
    meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet   one row per episode
    data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet
    videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4

The episodes table of v3.0 says where each episode lives: ``data/chunk_index``,
``data/file_index``, ``dataset_from_index``/``dataset_to_index`` (global row range) and,
per camera, ``videos/{key}/chunk_index``, ``videos/{key}/file_index``,
``videos/{key}/from_timestamp``, ``videos/{key}/to_timestamp`` (seconds inside the
shared mp4).
"""

from __future__ import annotations

from sieve.io.episodes import INDEX_COLUMNS

__all__ = [
    "CHUNK_DIR_V2",
    "CODEBASE_V3",
    "DATA_PATH_V2",
    "DATA_PATH_V3",
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_DATA_FILE_SIZE_MB",
    "DEFAULT_FEATURES",
    "DEFAULT_VIDEO_FILE_SIZE_MB",
    "EPISODES_DIR_V3",
    "EPISODES_JSONL",
    "EPISODES_PATH_V3",
    "EPISODES_STATS_JSONL",
    "EPISODE_COLUMNS",
    "INDEX_COLUMNS",
    "INFO_PATH",
    "SIEVE_EXPORT_PATH",
    "STATS_PATH",
    "SUPPORTED_VERSIONS",
    "TASKS_JSONL",
    "TASKS_PARQUET",
    "VIDEO_PATH_V2",
    "VIDEO_PATH_V3",
    "data_path_v2",
    "data_path_v3",
    "episodes_path_v3",
    "video_column",
    "video_path_v2",
    "video_path_v3",
]

SUPPORTED_VERSIONS = ("v2.0", "v2.1", "v3.0")
CODEBASE_V3 = "v3.0"

# --- shared -----------------------------------------------------------------------------
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
DEFAULT_CHUNK_SIZE = 1000  # files (v3) or episodes (v2) per chunk directory
DEFAULT_DATA_FILE_SIZE_MB = 100
DEFAULT_VIDEO_FILE_SIZE_MB = 200
# Written by `sieve export`: which original episode each new episode came from.
SIEVE_EXPORT_PATH = "meta/sieve_export.json"

# The per-frame bookkeeping columns every LeRobot dataset carries, with their features.
DEFAULT_FEATURES: dict[str, dict[str, object]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
# INDEX_COLUMNS (imported above, shared with the RLDS reader) are these keys, in this order

# --- v2.0 / v2.1 ------------------------------------------------------------------------
EPISODES_JSONL = "meta/episodes.jsonl"
TASKS_JSONL = "meta/tasks.jsonl"
EPISODES_STATS_JSONL = "meta/episodes_stats.jsonl"
CHUNK_DIR_V2 = "chunk-{episode_chunk:03d}"
DATA_PATH_V2 = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO_PATH_V2 = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"

# --- v3.0 -------------------------------------------------------------------------------
TASKS_PARQUET = "meta/tasks.parquet"
EPISODES_DIR_V3 = "meta/episodes"
_CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
EPISODES_PATH_V3 = EPISODES_DIR_V3 + "/" + _CHUNK_FILE + ".parquet"
DATA_PATH_V3 = "data/" + _CHUNK_FILE + ".parquet"
VIDEO_PATH_V3 = "videos/{video_key}/" + _CHUNK_FILE + ".mp4"

# Columns of the v3.0 episodes table (besides the per-camera ones and ``stats/...``).
EPISODE_COLUMNS = (
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
    "meta/episodes/chunk_index",
    "meta/episodes/file_index",
)


def video_column(video_key: str, field: str) -> str:
    """Name of a per-camera column of the v3.0 episodes table.

    ``field`` is one of ``chunk_index``, ``file_index``, ``from_timestamp``, ``to_timestamp``.
    """
    return f"videos/{video_key}/{field}"


def data_path_v2(episode_index: int, chunks_size: int, template: str = DATA_PATH_V2) -> str:
    return template.format(episode_chunk=episode_index // chunks_size, episode_index=episode_index)


def video_path_v2(
    episode_index: int, video_key: str, chunks_size: int, template: str = VIDEO_PATH_V2
) -> str:
    return template.format(
        episode_chunk=episode_index // chunks_size,
        episode_index=episode_index,
        video_key=video_key,
    )


def data_path_v3(chunk_index: int, file_index: int, template: str = DATA_PATH_V3) -> str:
    return template.format(chunk_index=chunk_index, file_index=file_index)


def video_path_v3(
    video_key: str, chunk_index: int, file_index: int, template: str = VIDEO_PATH_V3
) -> str:
    return template.format(video_key=video_key, chunk_index=chunk_index, file_index=file_index)


def episodes_path_v3(chunk_index: int, file_index: int) -> str:
    return EPISODES_PATH_V3.format(chunk_index=chunk_index, file_index=file_index)
