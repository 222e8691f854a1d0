"""DATASET as a Hugging Face repo id, resolved offline through a hub cache laid out here."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.errors import ConfigError, DatasetFormatError
from sieve.io.hub import hub_cache_dir, looks_like_repo_id, parse_repo_id, resolve

SHA = "0123456789abcdef0123456789abcdef01234567"
SHA2 = "89abcdef0123456789abcdef0123456789abcdef"


def _cache(tmp_path: Path, repo: str = "lerobot/toy", *, revisions: dict[str, str] | None = None):
    """A hub cache holding ``repo`` at SHA (refs/main), a LeRobot dataset in the snapshot."""
    cache = tmp_path / "hf" / "hub"
    base = cache / ("datasets--" + repo.replace("/", "--"))
    snap = base / "snapshots" / SHA
    make_dataset(snap, version="v3.0", n_episodes=4, lengths=[20, 25, 30, 22], with_video=False)
    (base / "refs").mkdir(parents=True)
    for ref, sha in {"main": SHA, **(revisions or {})}.items():
        (base / "refs" / ref).write_text(sha)
    return cache, snap


@pytest.fixture
def offline(monkeypatch: pytest.MonkeyPatch) -> None:
    """No network: any attempt to reach the hub fails the test."""
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    for var in ("HF_HUB_CACHE", "HF_HOME", "XDG_CACHE_HOME"):
        monkeypatch.delenv(var, raising=False)


@pytest.mark.parametrize(
    ("text", "ok"),
    [
        ("lerobot/aloha_sim_insertion_human", True),
        ("owner/name@v2.0", True),
        ("owner/name@" + SHA, True),
        ("./owner/name", False),
        ("/abs/path", False),
        ("a/b/c", False),
        ("name", False),
        ("owner/", False),
        ("~/x", False),
    ],
)
def test_looks_like_repo_id(text: str, ok: bool) -> None:
    assert looks_like_repo_id(text) is ok


def test_parse_repo_id() -> None:
    assert parse_repo_id("o/n") == ("o/n", None)
    assert parse_repo_id("o/n@main") == ("o/n", "main")
    with pytest.raises(ConfigError):
        parse_repo_id("not a repo")


def test_cache_dir_from_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "home"))
    assert hub_cache_dir() == tmp_path / "home" / "hub"
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "direct"))
    assert hub_cache_dir() == tmp_path / "direct"


@pytest.mark.usefixtures("offline")
def test_resolve_through_refs_main(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    cache, snap = _cache(tmp_path, revisions={"v1": SHA})
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    src = resolve("lerobot/toy")
    assert src.path == snap
    assert src.repo_id == "lerobot/toy"
    assert resolve("lerobot/toy@v1").path == snap  # a named ref
    assert resolve(f"lerobot/toy@{SHA}").path == snap  # a commit sha


@pytest.mark.usefixtures("offline")
def test_hf_home_is_respected(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    cache, snap = _cache(tmp_path)
    monkeypatch.setenv("HF_HOME", str(cache.parent))
    assert resolve("lerobot/toy").path == snap


@pytest.mark.usefixtures("offline")
def test_not_cached_names_allow_download(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    cache, _ = _cache(tmp_path)
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    with pytest.raises(DatasetFormatError, match="--allow-download") as info:
        resolve("lerobot/other")
    assert "local Hugging Face cache" in str(info.value)
    assert str(cache) in str(info.value)
    with pytest.raises(DatasetFormatError, match="revision 'v9'"):
        resolve("lerobot/toy@v9")  # a revision that is not cached


@pytest.mark.usefixtures("offline")
def test_local_path_wins(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache, _ = _cache(tmp_path)
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.chdir(tmp_path)
    local = make_dataset(
        tmp_path / "lerobot" / "toy", version="v3.0", n_episodes=2, lengths=[10, 12],
        with_video=False,
    )  # fmt: skip
    assert resolve("lerobot/toy").path == Path("lerobot/toy")
    assert resolve("lerobot/toy").repo_id is None
    assert main(["inspect", "lerobot/toy"]) == 0
    assert "episodes     2" in capsys.readouterr().out
    shutil.rmtree(local)
    assert main(["inspect", "lerobot/toy"]) == 0  # now the cached repo
    assert "episodes     4" in capsys.readouterr().out


@pytest.mark.usefixtures("offline")
def test_cli_inspect_and_select_by_repo_id(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache, snap = _cache(tmp_path)
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    assert main(["inspect", "lerobot/toy", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["root"] == str(snap)
    assert summary["episodes"] == 4
    out = tmp_path / "run"
    argv = ["select", "lerobot/toy", "--budget", "2", "--out", str(out), "--no-progress"]
    assert main(argv) == 0
    selection = json.loads((out / "selection.json").read_text())
    assert selection["dataset"]["repo_id"] == "lerobot/toy"
    assert selection["dataset"]["path"] == str(snap.resolve())
    assert len(selection["selected_episodes"]) == 2
    # segment and export take repo ids too
    assert main(["segment", "lerobot/toy", "--out", str(tmp_path / "seg"), "--no-progress"]) == 0
    export = tmp_path / "subset"
    argv = ["export", "lerobot/toy", "--selection", str(out / "selection.json")]
    assert main([*argv, "--out", str(export), "--no-progress"]) == 0
    assert (export / "meta" / "info.json").is_file()


@pytest.mark.usefixtures("offline")
def test_cli_missing_repo_id(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache, _ = _cache(tmp_path)
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    assert main(["inspect", "someone/not-here"]) != 0
    err = capsys.readouterr().err
    assert "not-here" in err
    assert "--allow-download" in err


def test_allow_download_calls_snapshot_download(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """--allow-download: a snapshot download (stubbed: no network in tests)."""
    import huggingface_hub

    calls = []

    def fake(repo_id: str, **kw: object) -> str:
        calls.append((repo_id, kw))
        return str(tmp_path)

    monkeypatch.setattr(huggingface_hub, "snapshot_download", fake)
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)  # downloads are stubbed here
    assert resolve("o/n@dev", allow_download=True).path == tmp_path
    repo, kw = calls[0]
    assert repo == "o/n"
    assert kw["repo_type"] == "dataset"
    assert kw["revision"] == "dev"
    assert kw["local_files_only"] is False
    resolve("o/n")
    assert calls[1][1]["local_files_only"] is True
