"""Write small RLDS / TFDS builder directories without TensorFlow (tests, demos, converters).

The layout and encoding follow what ``tfds.core.GeneratorBasedBuilder`` writes (checked
against tensorflow-datasets 4.9.10, see docs/rlds.md): ``<root>/<name>/<version>/`` with
``dataset_info.json``, ``features.json`` and ``<name>-<split>.tfrecord-XXXXX-of-YYYYY``
shards of ``tf.train.Example`` records, one per episode, whose step features are stored
flattened under ``steps/...``. TFDS itself reads what this writes.

>>> write_rlds(tmp, "toy", {"train": episodes}, step_features={
...     "observation/state": ("float32", (7,)), "action": ("float32", (7,)),
...     "observation/image_0": ("image", (64, 64, 3)), "is_first": ("bool", ()),
... })  # doctest: +SKIP

Each episode is ``{"steps": {key: array (T, *shape) or list of T images / strings},
"metadata": {key: value}}``; ``language_instruction`` is a text step feature.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sieve.io.rlds import tfrecord

__all__ = ["write_rlds"]

_P = "tensorflow_datasets.core.features."


def _feature_json(dtype: str, shape: tuple[int, ...]) -> dict[str, Any]:
    dims = {"dimensions": [str(d) for d in shape]} if shape else {}
    if dtype == "image":
        return {
            "pythonClassName": _P + "image_feature.Image",
            "image": {"shape": dims, "dtype": "uint8", "encodingFormat": "png"},
        }
    if dtype == "text":
        return {"pythonClassName": _P + "text_feature.Text", "text": {}}
    cls = "scalar.Scalar" if not shape else "tensor_feature.Tensor"
    return {
        "pythonClassName": _P + cls,
        "tensor": {"shape": dims, "dtype": dtype, "encoding": "none"},
    }


def _nest(flat: Mapping[str, dict[str, Any]]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for key, leaf in flat.items():
        node = tree
        *parents, last = key.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = leaf

    def wrap(node: dict[str, Any]) -> dict[str, Any]:
        return {
            "pythonClassName": _P + "features_dict.FeaturesDict",
            "featuresDict": {
                "features": {k: (v if "pythonClassName" in v else wrap(v)) for k, v in node.items()}
            },
        }

    return wrap(tree)


def _png(frame: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _encode(dtype: str, values: Any) -> tfrecord.Feature:
    if dtype == "image":
        return "bytes", [v if isinstance(v, bytes) else _png(v) for v in values]
    if dtype == "text":
        return "bytes", [v.encode("utf-8") if isinstance(v, str) else bytes(v) for v in values]
    arr = np.asarray(values)
    if dtype.startswith("float"):
        return "float", arr.astype(np.float32).reshape(-1)
    if dtype == "uint64":
        return "int64", arr.astype(np.uint64).view(np.int64).reshape(-1)
    return "int64", arr.astype(np.int64).reshape(-1)


def write_rlds(
    root: str | Path,
    name: str,
    splits: Mapping[str, Sequence[Mapping[str, Any]]],
    *,
    step_features: Mapping[str, tuple[str, tuple[int, ...]]],
    metadata_features: Mapping[str, tuple[str, tuple[int, ...]]] | None = None,
    version: str = "1.0.0",
    episodes_per_shard: int | None = None,
) -> Path:
    """Write ``splits`` ({split: [episode, ...]}) as ``root/name/version``; returns that path.

    ``step_features`` / ``metadata_features``: ``{key: (dtype, shape)}`` with dtype a numpy
    dtype name, ``"image"`` (uint8 HxWx3, stored as PNG) or ``"text"``.
    """
    metadata_features = dict(metadata_features or {})
    out = Path(root) / name / version
    out.mkdir(parents=True, exist_ok=True)
    steps = {k: _feature_json(d, tuple(s)) for k, (d, s) in step_features.items()}
    top: dict[str, Any] = {
        "steps": {
            "pythonClassName": _P + "dataset_feature.Dataset",
            "sequence": {"feature": _nest(steps), "length": "-1"},
        }
    }
    if metadata_features:
        meta = {k: _feature_json(d, tuple(s)) for k, (d, s) in metadata_features.items()}
        top["episode_metadata"] = _nest(meta)
    features_json = {
        "pythonClassName": _P + "features_dict.FeaturesDict",
        "featuresDict": {"features": top},
    }
    (out / "features.json").write_text(json.dumps(features_json, indent=4), encoding="utf-8")
    split_info = []
    for split, episodes in splits.items():
        per = episodes_per_shard or max(len(episodes), 1)
        chunks = [list(episodes[i : i + per]) for i in range(0, len(episodes), per)] or [[]]
        n = len(chunks)
        nbytes = 0
        for i, chunk in enumerate(chunks):
            records = []
            for ep in chunk:
                feats: dict[str, tfrecord.Feature] = {}
                for key, (dtype, _) in step_features.items():
                    feats[f"steps/{key}"] = _encode(dtype, ep["steps"][key])
                for key, (dtype, _) in metadata_features.items():
                    value = ep.get("metadata", {})[key]
                    feats[f"episode_metadata/{key}"] = _encode(
                        dtype, [value] if dtype == "text" else value
                    )
                records.append(tfrecord.encode_example(feats))
            path = out / f"{name}-{split}.tfrecord-{i:05d}-of-{n:05d}"
            tfrecord.write_records(path, records)
            nbytes += path.stat().st_size
        split_info.append(
            {
                "filepathTemplate": "{DATASET}-{SPLIT}.{FILEFORMAT}-{SHARD_X_OF_Y}",
                "name": split,
                "numBytes": str(nbytes),
                "shardLengths": [str(len(c)) for c in chunks],
            }
        )
    info = {
        "fileFormat": "tfrecord",
        "moduleName": "sieve.io.rlds.writer",
        "name": name,
        "splits": split_info,
        "version": version,
    }
    (out / "dataset_info.json").write_text(json.dumps(info, indent=2), encoding="utf-8")
    return out
