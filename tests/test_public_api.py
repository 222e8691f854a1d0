"""The top-level API: every name in ``sieve.__all__`` resolves, and import stays light."""

from __future__ import annotations

import subprocess
import sys

import pytest

import sieve


@pytest.mark.parametrize("name", sieve.__all__)
def test_every_public_name_resolves(name):
    assert getattr(sieve, name) is not None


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
    run = sieve.select_from_dataset(data, 10, config=sieve.SelectConfig(seed=0))
    assert len(run.selected) == 10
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
