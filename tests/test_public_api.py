"""The top-level API: every name in ``sieve.__all__`` resolves, and import stays light."""

from __future__ import annotations

import subprocess
import sys

import pytest

import sieve


@pytest.mark.parametrize("name", sieve.__all__)
def test_every_public_name_resolves(name):
    assert getattr(sieve, name) is not None


def test_select_is_the_one_entry_and_the_stage_configs_are_public():
    assert "select" in sieve.__all__
    for name in ("select_from_dataset", "select_from_features", "select_from_arrays"):
        assert name not in sieve.__all__
        assert callable(getattr(sieve, name))  # still resolved, for one release
    stages = ["SegmentConfig", "EncodeConfig", "PrimitiveConfig", "ScopeConfig"]
    stages += ["QualityConfig", "AllocationConfig", "WithinConfig"]
    assert set(stages) <= set(sieve.__all__)
    assert sieve.SelectConfig().within == sieve.WithinConfig()


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        sieve.nope  # noqa: B018


def test_import_sieve_does_not_import_heavy_packages():
    code = (
        "import sys, sieve; heavy = [m for m in ('torch', 'sklearn', 'transformers', 'ray',"
        " 'metaworld', 'plotly', 'av') if m in sys.modules]; print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_select_and_export_through_the_top_level_api(tmp_path):
    data = sieve.default_dataset_path()
    config = sieve.SelectConfig(within=sieve.WithinConfig(order="random"), seed=0)
    run = sieve.select(data, 10, method="sieve", config=config)
    assert len(run.selected) == 10
    assert (
        run.selected
        == sieve.select(data, 10, method="sieve", options={"within": "random"}).selected
    )
    result = sieve.export_subset(data, list(run.selected), tmp_path / "subset")
    reader = sieve.open_dataset(tmp_path / "subset")
    assert reader.num_episodes == 10
    assert result is not None


def test_the_old_open_dataset_paths_still_work_with_a_warning(tmp_path) -> None:
    import pytest

    import sieve
    import sieve.io.lerobot
    import sieve.io.lerobot.reader
    from factories import make_dataset
    from sieve.io.dispatch import open_dataset

    root = make_dataset(tmp_path / "ds", n_episodes=2, with_video=False)
    assert sieve.open_dataset is open_dataset
    for module in (sieve.io.lerobot.reader, sieve.io.lerobot):
        with pytest.warns(DeprecationWarning, match="moved to sieve.io.dispatch.open_dataset"):
            old = module.open_dataset
        assert old is open_dataset
        assert old(root).num_episodes == 2
    with pytest.raises(AttributeError):
        _ = sieve.io.lerobot.reader.no_such_name
