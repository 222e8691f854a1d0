"""A mixture run's top-level files: ``mixture.json`` and the snippets beside it.

``mixture.json`` says, per dataset of the mixture, where it came from, its episodes and
frames before and after the selection, the share kept, and two sampling weights: by
frames (each dataset's share of the kept frames: what uniform sampling over the union of
the kept episodes' frames gives) and by episodes (its share of the kept episodes). The
snippets put the same numbers into the shapes training stacks read:

- ``lerobot_episodes.py`` / ``lerobot_args.txt``: per dataset its kept episode list
  (``LeRobotDataset(repo_id, root=..., episodes=[...])``, ``--dataset.episodes=[...]``);
- ``openvla_octo_mixture.py``: a list of ``(name, weight)`` pairs, the shape of Open
  X-Embodiment's named mixtures in OpenVLA and Octo;
- ``gr00t_mix_ratio.yaml``: one entry per dataset with its ``mix_ratio`` (GR00T's
  ``SingleDatasetConfig``: ``dataset_paths``, ``embodiment_tag``, ``mix_ratio``);
- ``starvla_mixture.py``: a named mixture of ``(name, weight, robot_type)`` triples, the
  shape of starVLA's dataset mixtures.

Every snippet starts with comment lines saying how its numbers were computed. The file
contents depend only on the selection (no times), so a rerun writes the same bytes.
"""

from __future__ import annotations

import json
import pprint
import shlex
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sieve._version import __version__
from sieve.io.atomic import write_text_atomic

__all__ = [
    "MIXTURE_FILE",
    "SNIPPET_FILES",
    "DatasetOutcome",
    "mixture_doc",
    "write_mixture",
]

MIXTURE_FILE = "mixture.json"
LEROBOT_PY = "lerobot_episodes.py"
LEROBOT_ARGS = "lerobot_args.txt"
OXE_PY = "openvla_octo_mixture.py"
GR00T_YAML = "gr00t_mix_ratio.yaml"
STARVLA_PY = "starvla_mixture.py"
SNIPPET_FILES = (LEROBOT_PY, LEROBOT_ARGS, OXE_PY, GR00T_YAML, STARVLA_PY)

_FORMAT = 1
_DIGITS = 6  # weights in the snippets; mixture.json keeps full precision


@dataclass(frozen=True)
class DatasetOutcome:
    """What one dataset of a mixture gave: its pool (episode -> frames) and its selection.

    ``folder`` is None when its share of the budget was 0 episodes (no run was made).
    """

    name: str
    source: str
    path: str
    repo_id: str | None
    robot_type: str | None
    lengths: Mapping[int, int]
    selected: Sequence[int]
    budget_episodes: int
    folder: str | None
    keep_all: bool = False
    floor: float | None = None
    cap: float | None = None
    #: split-specific numbers (exposure: guaranteed_episodes, proportional_episodes)
    extra: Mapping[str, Any] = field(default_factory=dict)


def _share(part: float, whole: float) -> float:
    return float(part) / float(whole) if whole else 0.0


def mixture_doc(
    outcomes: Sequence[DatasetOutcome],
    *,
    budget: float | int,
    budget_episodes: int,
    dataset_split: str,
    method: str,
    seed: int,
    about: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The content of ``mixture.json`` (JSON-able, without times); ``about``: what the
    split adds at the top level (exposure: dataset_floor, primitives, coverage)."""
    rows: list[dict[str, Any]] = []
    for o in outcomes:
        kept = sorted(int(e) for e in o.selected)
        rows.append(
            {
                "name": o.name,
                "source": o.source,
                "path": o.path,
                "repo_id": o.repo_id,
                "robot_type": o.robot_type,
                "folder": o.folder,
                "selection": None if o.folder is None else f"{o.folder}/selection.json",
                "budget_episodes": int(o.budget_episodes),
                "keep_all": o.keep_all,
                "floor": o.floor,
                "cap": o.cap,
                "episodes_before": len(o.lengths),
                "frames_before": int(sum(o.lengths.values())),
                "episodes_after": len(kept),
                "frames_after": int(sum(o.lengths[e] for e in kept)),
                "selected_episodes": kept,
                **o.extra,
            }
        )
    kept_eps = sum(r["episodes_after"] for r in rows)
    kept_frames = sum(r["frames_after"] for r in rows)
    for r in rows:
        r["kept_share"] = _share(r["episodes_after"], r["episodes_before"])
        r["kept_share_frames"] = _share(r["frames_after"], r["frames_before"])
        r["weight_by_frames"] = _share(r["frames_after"], kept_frames)
        r["weight_by_episodes"] = _share(r["episodes_after"], kept_eps)
    return {
        "format": _FORMAT,
        "version": __version__,
        "method": method,
        "seed": int(seed),
        "budget": budget,
        "budget_episodes": int(budget_episodes),
        "dataset_split": dataset_split,
        "episodes_before": sum(r["episodes_before"] for r in rows),
        "frames_before": sum(r["frames_before"] for r in rows),
        "episodes_after": kept_eps,
        "frames_after": kept_frames,
        "datasets": rows,
        **(about or {}),
    }


def write_mixture(out: str | Path, doc: Mapping[str, Any]) -> list[Path]:
    """Write the snippets, then ``mixture.json`` (last), each atomically; their paths."""
    out = Path(out)
    texts = {
        LEROBOT_PY: _lerobot_py(doc),
        LEROBOT_ARGS: _lerobot_args(doc),
        OXE_PY: _oxe_py(doc),
        GR00T_YAML: _gr00t_yaml(doc),
        STARVLA_PY: _starvla_py(doc),
        MIXTURE_FILE: json.dumps(doc, indent=2, sort_keys=True, allow_nan=False) + "\n",
    }
    return [write_text_atomic(out / name, text) for name, text in texts.items()]


# -- the snippets ------------------------------------------------------------------------------


def _header(doc: Mapping[str, Any], lines: Sequence[str]) -> str:
    head = [
        f"Written by sieve {doc['version']} (sieve select, several datasets):"
        f" {doc['episodes_after']} of {doc['episodes_before']} episodes kept over"
        f" {len(doc['datasets'])} datasets, method {doc['method']}, seed {doc['seed']},"
        f" budget {doc['budget']!r} split {doc['dataset_split']}.",
        *lines,
        "The numbers come from mixture.json beside this file.",
    ]
    return "".join(f"# {line}\n" for line in head)


_WEIGHT_NOTE = (
    "Each weight is the dataset's share of the kept frames (weight_by_frames), so sampling"
    " by these weights draws frames as uniformly over the union of the kept episodes."
)


def _kept(doc: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """The datasets that keep at least one episode."""
    return [r for r in doc["datasets"] if r["episodes_after"] > 0]


def _weight(row: Mapping[str, Any]) -> float:
    return round(float(row["weight_by_frames"]), _DIGITS)


def _lerobot_py(doc: Mapping[str, Any]) -> str:
    rows = [
        {
            "name": r["name"],
            "repo_id": r["repo_id"] or r["name"],
            "root": r["path"],
            "episodes": r["selected_episodes"],
        }
        for r in _kept(doc)
    ]
    head = _header(
        doc,
        [
            "Per dataset, the episodes SIEVE kept (the selected_episodes of its selection.json).",
            "Load each with lerobot: LeRobotDataset(d['repo_id'], root=d['root'],"
            " episodes=d['episodes']).",
        ],
    )
    return head + "SIEVE_EPISODES = " + pprint.pformat(rows, sort_dicts=False, width=100) + "\n"


def _lerobot_args(doc: Mapping[str, Any]) -> str:
    head = _header(
        doc,
        [
            "One line per dataset: the lerobot-train flags that train on its kept episodes"
            " in place (lerobot trains on one dataset per run).",
        ],
    )
    lines = []
    for r in _kept(doc):
        episodes = "[" + ",".join(str(e) for e in r["selected_episodes"]) + "]"
        lines.append(
            f"--dataset.repo_id={shlex.quote(r['repo_id'] or r['name'])}"
            f" --dataset.root={shlex.quote(r['path'])} --dataset.episodes={episodes}\n"
        )
    return head + "".join(lines)


def _oxe_py(doc: Mapping[str, Any]) -> str:
    pairs = [(r["name"], _weight(r)) for r in _kept(doc)]
    head = _header(
        doc,
        [
            _WEIGHT_NOTE,
            "Shape: OXE_NAMED_MIXTURES entries of OpenVLA and Octo, (dataset name, weight).",
            "These are absolute weights: use them with balance_weights=False. With"
            " balance_weights=True on datasets cut to the kept episodes, weight 1.0 each"
            " gives the same sampling. Rename the datasets to the names your registry uses.",
        ],
    )
    return head + "SIEVE_MIXTURE = " + pprint.pformat(pairs, width=100) + "\n"


def _gr00t_yaml(doc: Mapping[str, Any]) -> str:
    head = _header(
        doc,
        [
            _WEIGHT_NOTE,
            "Shape: GR00T's data config, a list of datasets, each with the fields of its"
            " SingleDatasetConfig (dataset_paths, embodiment_tag, mix_ratio). GR00T"
            " normalises the ratios over the list; its balance_dataset_weights also scales"
            " by dataset length: turn it off to use these ratios as they are. Put your"
            " robot's embodiment tag where it says new_embodiment.",
        ],
    )
    lines = ["datasets:\n"]
    for r in _kept(doc):
        lines.append(f"  # {json.dumps(r['name'])[1:-1]}\n")
        lines.append(f"  - dataset_paths: [{json.dumps(r['path'])}]\n")
        lines.append("    embodiment_tag: new_embodiment\n")
        lines.append(f"    mix_ratio: {_weight(r)!r}\n")
    return head + "".join(lines)


def _starvla_py(doc: Mapping[str, Any]) -> str:
    triples = [(r["name"], _weight(r), r["robot_type"] or "") for r in _kept(doc)]
    head = _header(
        doc,
        [
            _WEIGHT_NOTE,
            "Shape: a starVLA named mixture, (dataset name, weight, robot type); the third"
            " field is the dataset's robot_type from its metadata: put the data config name"
            " your starVLA setup uses.",
        ],
    )
    body = pprint.pformat({"sieve_mixture": triples}, width=100)
    return head + "DATASET_NAMED_MIXTURES = " + body + "\n"
