"""selection.json's text: the json module's, byte for byte, written by its C encoder."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sieve.io.json_text import dumps_indented
from sieve.io.selection_files import _dumps, task_counts, to_jsonable


def _reference(obj: object) -> str:
    return json.dumps(obj, sort_keys=True, indent=2, allow_nan=False)


@pytest.mark.parametrize(
    "obj",
    [
        {},
        [],
        [{}],
        [[]],
        {"a": [], "b": {}},
        1.5,
        "x",
        None,
        True,
        [1, [2, [3, []]]],
        (1, 2.25, None, False, "t"),
        {"b": {"c": [1, 2.5, None, True, 'q"uo\\te \u00e9 \n %s {} ,\n ']}, "a": [[{"z": 1}]]},
        [{"a": 1, "b": "%s"}, {"a": 2, "b": "\n"}],  # a table: its column path
        [{"a": 1}, {"b": 1}],  # the same number of keys, not the same keys
        [{"a": 1}, {"a": [1]}],  # a value that is not a scalar
        [{"a": 1}, {"a": 1, "b": 2}],
        [{"a": 1}, 3, "x"],
        [1e300, -0.0, 1e-7, 12345678901234567890],
        {"k\u00e9y": {"z": 1, "a": 2}, "": []},
    ],
)
def test_the_text_of_the_json_module(obj: object) -> None:
    assert dumps_indented(obj) == _reference(obj)


def test_nan_is_refused_as_the_json_module_refuses_it() -> None:
    for obj in ([float("nan")], {"a": float("inf")}, [{"a": float("nan")}, {"a": 1.0}]):
        with pytest.raises(ValueError, match="JSON compliant"):
            dumps_indented(obj)


def test_a_random_selection_document(tmp_path: Path) -> None:
    """A document shaped like selection.json at scale (selected ids, per-task rows,
    nested curves with numpy values) gives the json module's text; the numpy values are
    converted as before (non-finite floats to null)."""
    rng = np.random.default_rng(7)
    tasks = [f'task {i % 97} \u00e9"{i % 5}' for i in range(5000)]
    kept = rng.random(5000) < 0.5
    doc = {
        "selected_episodes": np.flatnonzero(kept).astype(np.int64),
        "tasks": task_counts(tasks, kept),
        "k_curve": [
            {"k": np.int64(k), "J": np.float64(rng.random()), "R": float("nan")} for k in range(9)
        ],
        "pattern_distribution": {
            "before": [{"pattern": [1, 2], "count": np.int32(3), "share": 0.25}],
            "after": np.array([[0.5, np.inf], [1.0, 2.0]]),
        },
        "flags": np.array([True, False]),
        "path": tmp_path,
        "none": None,
    }
    text = _dumps(doc)
    plain = to_jsonable(doc)
    assert text == _reference(plain) + "\n"
    assert plain["k_curve"][0]["R"] is None
    assert plain["pattern_distribution"]["after"][0] == [0.5, None]
    assert json.loads(text)["selected_episodes"] == np.flatnonzero(kept).tolist()
