"""``--primitives auto``: when two datasets of one robot share a primitive vocabulary.

The proprio encoder standardises every feature on its own dataset's statistics, so a
dataset that stores its state in other units (every value x 100) has the same features as
one in the original units, and sharing is right; a gripper stored with the other sign
mirrors its features, and another robot type is another space: auto keeps those per
dataset. Each pair is one dataset written by the test factory and a copy of it rewritten
in other conventions (the same episodes, recorded differently).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from factories import make_dataset
from sieve.cli import main

COMMON = ["--method", "sieve-plus", "--gripper", "action[-1]", "--k", "2", "--no-progress"]
PATTERNS = [[], [8], [8, 16], [5, 12, 20, 26], [10, 20], [6, 30]]


@pytest.fixture(scope="module")
def original(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("inputs")
    return make_dataset(root / "arm", n_episodes=18, seed=5, lengths=[36] * 18,
                        gripper=[PATTERNS[i % 6] for i in range(18)], with_video=False,
                        tasks=["pick up the cube"], state_dim=3, action_dim=2)  # fmt: skip


def _scaled(column: pa.ChunkedArray, factors: np.ndarray) -> pa.ChunkedArray:
    """A list-of-float column with each dimension multiplied by its factor."""
    chunks = []
    for chunk in column.chunks:
        width = len(factors)
        flat = np.asarray(pc.list_flatten(chunk).to_numpy(zero_copy_only=False))
        values = (flat.reshape(-1, width) * factors).astype(flat.dtype).reshape(-1)
        offsets = np.arange(0, values.size + 1, width, dtype=np.int32)
        rebuilt = pa.ListArray.from_arrays(pa.array(offsets), pa.array(values))
        chunks.append(rebuilt.cast(chunk.type))
    return pa.chunked_array(chunks, type=column.type)


def _recorded_otherwise(
    src: Path, dst: Path, *, state: float = 1.0, invert_gripper: bool = False,
    robot_type: str | None = None,
) -> Path:  # fmt: skip
    """A copy of ``src`` whose state is stored x ``state``, whose gripper action (the last
    action dimension) is negated, or whose robot type is another."""
    shutil.copytree(src, dst)
    for path in sorted((dst / "data").rglob("*.parquet")):
        table = pq.read_table(path)
        s = table.column("observation.state")
        a = table.column("action")
        width_s = len(np.asarray(s.chunk(0)[0].as_py()))
        width_a = len(np.asarray(a.chunk(0)[0].as_py()))
        flip = np.ones(width_a)
        flip[-1] = -1.0 if invert_gripper else 1.0
        table = table.set_column(
            table.column_names.index("observation.state"), "observation.state",
            _scaled(s, np.full(width_s, state)),
        )  # fmt: skip
        table = table.set_column(table.column_names.index("action"), "action", _scaled(a, flip))
        pq.write_table(table, path)
    if robot_type is not None:
        info_path = dst / "meta" / "info.json"
        info = json.loads(info_path.read_text())
        info["robot_type"] = robot_type
        info_path.write_text(json.dumps(info, indent=2))
    return dst


def _mixture(tmp_path: Path, a: Path, b: Path, *, b_invert: bool = False) -> dict:
    toml = tmp_path / "mix.toml"
    invert = "gripper_invert = true\n" if b_invert else ""
    toml.write_text(
        'dataset_split = "exposure"\n'
        f'[[datasets]]\nsource = "{a}"\nname = "a"\n'
        f'[[datasets]]\nsource = "{b}"\nname = "b"\n{invert}'
    )
    out = tmp_path / "mix"
    assert main(["select", "--mixture", str(toml), "--budget", "12", "--out", str(out),
                 *COMMON]) == 0  # fmt: skip
    return json.loads((out / "mixture.json").read_text())


def _features(folder: Path) -> np.ndarray:
    """The standardised segment features a run cached, in (episode, segment) order."""
    from sieve.encoders.store import EmbeddingStore
    from sieve.pipeline.mixture_primitives import feature_store

    selection = json.loads((folder / "selection.json").read_text())
    store = feature_store(folder, selection)
    assert store is not None
    chunks = list(EmbeddingStore(store[0], store[1]).iter_chunks())
    ep = np.concatenate([c[0] for c in chunks])
    seg = np.concatenate([c[1] for c in chunks])
    values = np.concatenate([c[2] for c in chunks], axis=0)
    return values[np.lexsort((seg, ep))]


def test_other_units_are_standardised_away_and_share(tmp_path, original):
    b = _recorded_otherwise(original, tmp_path / "in" / "arm_cm", state=100.0)
    doc = _mixture(tmp_path, original, b)
    assert doc["primitives"] == "shared"
    assert "same columns" in doc["primitives_reason"]
    fa, fb = _features(tmp_path / "mix" / "a"), _features(tmp_path / "mix" / "b")
    assert fa.shape == fb.shape
    np.testing.assert_allclose(fb, fa, atol=1e-4)
    # one space: the same episodes give the same terms, none is only one dataset's
    for name in ("a", "b"):
        assert doc["coverage"]["datasets"][name]["only_here_before"] == 0


def test_a_gripper_of_the_other_polarity_keeps_its_own_primitives(tmp_path, original):
    b = _recorded_otherwise(original, tmp_path / "in" / "arm_inv", invert_gripper=True)
    doc = _mixture(tmp_path, original, b, b_invert=True)
    assert doc["primitives"] == "per-dataset"
    assert "gripper polarities" in doc["primitives_reason"]
    assert "coverage" not in doc
    # the reason in the data: the same segments, the gripper's features mirrored
    fa, fb = _features(tmp_path / "mix" / "a"), _features(tmp_path / "mix" / "b")
    assert fa.shape == fb.shape
    mirrored = np.isclose(fb, -fa, atol=1e-4).all(axis=0) & ~np.isclose(fa, 0, atol=1e-3).all(
        axis=0
    )
    same = np.isclose(fb, fa, atol=1e-4).all(axis=0)
    assert mirrored.any()
    assert (mirrored | same).all()


def test_another_robot_type_keeps_its_own_primitives(tmp_path, original):
    b = _recorded_otherwise(original, tmp_path / "in" / "other", robot_type="other_arm")
    doc = _mixture(tmp_path, original, b)
    assert doc["primitives"] == "per-dataset"
    assert "robot types" in doc["primitives_reason"]
    # asked for, the same two are shared (one width): the option still decides
    toml = (
        (tmp_path / "mix.toml")
        .read_text()
        .replace(
            'dataset_split = "exposure"\n', 'dataset_split = "exposure"\nprimitives = "shared"\n'
        )
    )
    (tmp_path / "mix2.toml").write_text(toml)
    out = tmp_path / "mix2"
    assert main(["select", "--mixture", str(tmp_path / "mix2.toml"), "--budget", "12",
                 "--out", str(out), *COMMON]) == 0  # fmt: skip
    assert json.loads((out / "mixture.json").read_text())["primitives"] == "shared"
