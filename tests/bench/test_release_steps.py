"""`[pool] release_steps`: demonstrations that stop at their first success, or go on with the
scripted release (the default, which keeps the cache keys of earlier pools)."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import pytest

from sieve.bench import runner
from sieve.bench.config import load_bench_config
from sieve.errors import ConfigError
from sieve.sim.generate import load_labels

pytest.importorskip("metaworld")


def _config(tmp_path: Path, release: str) -> Path:
    path = tmp_path / f"c{release or 'default'}.toml"
    path.write_text(
        '[pool]\ntasks=["reach-v3"]\nepisodes_per_task=2\nmix={clean=1.0}\nseed=3\n'
        f"max_steps=150\nimage_size=16\n{release}\n"
        '[selection]\nmethods=["random"]\nbudgets=[0.5]\n'
    )
    return path


def test_a_pool_without_release_ends_each_demonstration_at_its_first_success(tmp_path):
    default = load_bench_config(_config(tmp_path, ""))
    none = load_bench_config(_config(tmp_path, "release_steps=0"))
    assert default.pool.release_steps == 15
    assert none.pool.release_steps == 0

    def say(_msg: str) -> None:
        pass

    root_default = runner.build_pool(default, tmp_path / "out", say)
    root_none = runner.build_pool(none, tmp_path / "out", say)
    # the default pool keeps the key it had before the option existed
    key = asdict(default.pool)
    for name in ("task_text", "empty_task_fraction", "release_steps"):
        key.pop(name)
    assert root_default.name == f"metaworld-{runner._digest(key)}"
    assert root_none != root_default
    with_release = load_labels(root_default).to_pylist()
    without = load_labels(root_none).to_pylist()
    assert [r["success"] for r in with_release] == [True, True]
    assert [r["success"] for r in without] == [True, True]
    # same layouts, same expert: the episodes differ only by the 15 recorded release steps
    for rel, cut in zip(with_release, without, strict=True):
        assert rel["ended_by"] == "release"
        assert cut["ended_by"] == "success"
        assert cut["length"] == cut["success_step"] + 1
        assert rel["length"] == rel["success_step"] + 1 + 15
        assert rel["success_step"] == cut["success_step"]


def test_release_steps_out_of_range_is_named(tmp_path):
    with pytest.raises(ConfigError, match=r"pool.release_steps must be in \[0, 1000\], got -1"):
        load_bench_config(_config(tmp_path, "release_steps=-1"))
