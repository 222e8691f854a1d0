"""Task scopes from messy annotations (sieve.stages.task_scopes): normalised text, rare and empty
strings placed by structure, structural scopes when the text is near unique, and a budget
split that does not depend on the order of the strings."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from factories import make_dataset
from sieve.cli import main
from sieve.stages.scoped_allocation import split_budget
from sieve.stages.task_scopes import (
    normalise_task,
    resolve_scopes,
    structural_scopes,
    text_groups,
)


def _method_args(name: str) -> list[str]:
    """``--method NAME`` for the five methods, ``--preset NAME`` for the other variants."""
    return (
        ["--method", name]
        if name in ("sieve", "sieve-plus", "random", "deminf", "scizor")
        else ["--preset", name]
    )


def test_normalise_task() -> None:
    assert normalise_task("  Please PICK up the Cube!! ") == "pick up cube"
    assert normalise_task("robot, pick up cube...") == "pick up cube"
    assert normalise_task("Ｐick up cube") == "pick up cube"  # NFKC folds full-width letters
    assert normalise_task("") == normalise_task("the") == ""


def _vectors(true: np.ndarray, seed: int = 0) -> np.ndarray:
    """Unit vectors near one direction per true task."""
    rng = np.random.default_rng(seed)
    centres = np.eye(8)[: true.max() + 1] * 3.0
    v = centres[true] + rng.normal(0, 0.3, (true.size, 8))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_paraphrases_group_and_empty_strings_join_by_structure() -> None:
    true = np.repeat([0, 1, 2], 12)
    texts = {0: "pick up the cube", 1: "open the drawer", 2: "push the button"}
    tasks = []
    for i, t in enumerate(true):
        s = texts[int(t)]
        tasks.append(["", s.upper() + ".", "please " + s, s + "!", f"take {i}: {s}"][i % 5])
    scopes = resolve_scopes(tasks, _vectors(true), mode="auto")
    assert scopes.info["source"] == "text"
    assert scopes.info["scopes"] == 3
    assert scopes.info["placed_by_structure"] > 0
    # each scope is one true task: the paraphrases grouped, the empty and rare ones placed
    for s in range(3):
        assert len(set(true[scopes.scope == s].tolist())) == 1
    # a scope is named by the text its episodes carry most often, not its normalised form
    for s, name in enumerate(scopes.names):
        key = normalise_task(texts[int(true[scopes.scope == s][0])])
        members = [t for t, sc in zip(tasks, scopes.scope.tolist(), strict=True) if sc == s]
        spelled = [t for t in members if normalise_task(t) == key]  # not the placed ones
        assert normalise_task(name) == key
        assert max(spelled.count(m) for m in set(spelled)) == spelled.count(name)
    exact = resolve_scopes(tasks, None, mode="exact")
    assert exact.info["scopes"] == len(set(tasks))


def test_near_unique_text_falls_back_to_structure(caplog: pytest.LogCaptureFixture) -> None:
    true = np.repeat([0, 1, 2, 3], 15)
    tasks = [f"task variant {i} at place {i * 7 % 11}" if i % 3 else "" for i in range(60)]
    with caplog.at_level(logging.WARNING, logger="sieve"):
        scopes = resolve_scopes(tasks, _vectors(true, seed=1), mode="auto", seed=0)
    assert scopes.info["source"] == "structure"
    assert scopes.info["scopes"] == 4
    purity = sum(np.bincount(true[scopes.scope == s]).max() for s in range(4)) / 60
    assert purity == 1.0
    assert "does not group the episodes" in caplog.text
    # what the session check asks (sieve.stages.setup_warnings): the same verdict and the
    # same scopes, without the warning
    caplog.clear()
    assert text_groups(tasks) is False
    with caplog.at_level(logging.WARNING, logger="sieve"):
        alone = structural_scopes(_vectors(true, seed=1), seed=0)
    assert alone.tolist() == scopes.scope.tolist()
    assert caplog.text == ""
    assert text_groups(["pick up the cube", "Pick up the cube.", "", "open the drawer"] * 5)
    assert text_groups(["", "  ", "please"] * 10) is None  # no string says anything


def test_budget_split_ties_are_seeded_not_ordered() -> None:
    counts = [1] * 10
    by_order = split_budget(counts, 5)
    assert by_order.tolist() == [1] * 5 + [0] * 5  # the first version: earlier groups win
    seeded = [split_budget(counts, 5, tie_seed=s) for s in range(4)]
    assert all(s.sum() == 5 for s in seeded)
    assert len({tuple(s.tolist()) for s in seeded}) > 1
    assert split_budget([30, 10], 20, tie_seed=3).tolist() == [15, 5]  # no tie: proportional


def test_one_string_per_episode_keeps_every_task_and_warns_once(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Issue 20's annotation case: a string per episode used to give every one-episode
    "task" a share of half an episode, the earlier strings winning every remainder."""
    n = 24
    tasks = [f"do thing {i:02d} near spot {i % 5}" for i in range(n)]
    root = make_dataset(tmp_path / "ds", version="v3.0", n_episodes=n, with_video=False,
                        tasks=tasks)  # fmt: skip
    runs = {}
    for method in ("sieve-plus-order", "sieve-plus"):
        out = tmp_path / method
        caplog.clear()
        with caplog.at_level(logging.WARNING, logger="sieve"):
            argv = ["select", str(root), *_method_args(method), "--budget", "0.5", "--k", "2",
                    "--out", str(out), "--no-progress"]  # fmt: skip
            assert main(argv) == 0
        starving = [r for r in caplog.records if "proportional share" in r.getMessage()]
        assert len(starving) <= 1, [r.getMessage() for r in starving]
        runs[method] = json.loads((out / "selection.json").read_text())
    assert len(runs["sieve-plus-order"]["scopes"]) == n  # one scope per string
    plus = runs["sieve-plus"]
    assert plus["scope_source"]["source"] == "structure"
    assert len(plus["scopes"]) < n

    # the strings' order decides nothing: renaming them (so that they sort differently)
    # gives the same selection
    renamed = [f"{chr(ord('z') - i)} other wording {i}" for i in range(n)]
    root2 = make_dataset(tmp_path / "ds2", version="v3.0", n_episodes=n, with_video=False,
                         tasks=renamed)  # fmt: skip
    out = tmp_path / "renamed"
    argv = ["select", str(root2), "--method", "sieve-plus", "--budget", "0.5", "--k", "2",
            "--out", str(out), "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    again = json.loads((out / "selection.json").read_text())
    assert again["selected_episodes"] == plus["selected_episodes"]


def test_structural_scopes_of_a_large_pool_come_from_a_sample() -> None:
    """Above the sample size the clusters are fitted on a seeded sample and every episode
    joins its nearest centre: on separated tasks that is the same partition as a fit on
    every episode, and the assignment is sklearn's own ``predict``."""
    from sklearn.cluster import KMeans

    from sieve.stages.task_scopes import _nearest_centre, _structural_clusters

    true = np.repeat([0, 1, 2, 3, 4], 240)
    vectors = _vectors(true, seed=3)
    full_labels, k_full, _ = _structural_clusters(vectors, seed=0, fit_rows=10_000)
    sampled, k_sampled, _ = _structural_clusters(vectors, seed=0, fit_rows=300)
    assert k_full == k_sampled == 5
    # the same partition up to the names of the clusters
    pairs = set(zip(full_labels.tolist(), sampled.tolist(), strict=True))
    assert len(pairs) == 5
    again, _, _ = _structural_clusters(vectors, seed=0, fit_rows=300)
    np.testing.assert_array_equal(again, sampled)

    rng = np.random.default_rng(0)
    rows = rng.normal(size=(3000, 6))
    model = KMeans(n_clusters=7, n_init=1, random_state=0).fit(rows[:500])
    np.testing.assert_array_equal(
        _nearest_centre(rows, model.cluster_centers_, block=256), model.predict(rows)
    )


def test_episode_vectors_in_blocks_are_the_whole_computation() -> None:
    from sieve.stages.task_scopes import episode_vectors

    rng = np.random.default_rng(5)
    lengths = rng.integers(0, 5, 301)
    lengths[-1] = 2
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    z = rng.normal(size=(int(offsets[-1]), 6)).astype(np.float32)
    z[offsets[7] : offsets[8]] = 0.0  # an all-zero episode stays 0
    whole = np.zeros((300 + 1, 6))
    for i in range(301):
        if lengths[i]:
            s = z[offsets[i] : offsets[i + 1]].astype(np.float64).sum(axis=0)
            n = np.linalg.norm(s)
            whole[i] = s / n if n > 0 else 0.0
    for block in (1, 7, 64, 10_000):
        got = episode_vectors(z, offsets, block=block)
        np.testing.assert_allclose(got, whole, rtol=1e-12, atol=1e-15)
        np.testing.assert_array_equal(got, episode_vectors(z, offsets))
    assert not whole[lengths == 0].any()


def test_structure_names_count_each_string_once_as_every_episode_would() -> None:
    """The structural scopes' names come from one split per distinct string, weighted by
    how many of the scope's episodes carry it: the same words, counts and tie order as
    counting the words of every episode in turn (ties among the top three included)."""
    from collections import Counter

    from sieve.stages.task_scopes import _structure_names

    rng = np.random.default_rng(11)
    vocab = ["pick", "cube", "open", "drawer", "red", "blue", "slow", "left", "right", "mug"]
    strings = [""] + [
        " ".join(rng.choice(vocab, size=int(rng.integers(1, 4)), replace=False).tolist())
        for _ in range(40)
    ]
    norm = [strings[i] for i in rng.integers(0, len(strings), 3000).tolist()]
    labels = rng.integers(0, 6, 3000)
    labels[labels == 5] = 4  # scope 5 has no episode; scope 6 only unannotated ones
    labels[[i for i, t in enumerate(norm) if not t][:3]] = 6
    expected = []
    for s in range(7):
        members = [norm[i] for i in np.flatnonzero(labels == s) if norm[i]]
        common = Counter(w for t in members for w in set(t.split())).most_common(3)
        expected.append(
            f"structure {s}: " + " ".join(w for w, _ in common) if common else f"structure {s}"
        )
    assert _structure_names(norm, labels, 7) == expected
    assert expected[5] == "structure 5"
    assert expected[6] == "structure 6"


def test_the_silhouette_is_sklearns() -> None:
    from sklearn.metrics import silhouette_score
    from sklearn.metrics.pairwise import cosine_distances

    from sieve.stages.task_scopes import _silhouette

    rng = np.random.default_rng(11)
    rows = rng.normal(size=(400, 5))
    distances = cosine_distances(rows)
    for labels in (
        rng.integers(0, 2, 400),
        rng.integers(0, 9, 400) * 3 + 5,  # codes with gaps, as a sample of fitted labels has
        np.r_[np.zeros(399, np.int64), 1],  # a cluster of one point scores 0
    ):
        want = silhouette_score(distances, labels, metric="precomputed")
        assert _silhouette(distances, labels) == pytest.approx(want, abs=1e-12)


def test_the_structural_search_stops_after_the_score_falls(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Without task structure the silhouette falls from K = 2 on: the search stops
    STRUCTURE_PATIENCE candidates after its best; with 12 separated tasks the score rises
    to K = 12 and the search reaches it."""
    from sklearn.cluster import KMeans

    from sieve.stages.task_scopes import STRUCTURE_PATIENCE, _structural_clusters

    tried: list[int] = []
    fit = KMeans.fit

    def counting_fit(self: KMeans, *args: object, **kwargs: object) -> KMeans:
        tried.append(int(self.n_clusters))
        return fit(self, *args, **kwargs)

    monkeypatch.setattr(KMeans, "fit", counting_fit)
    rng = np.random.default_rng(2)
    blob = rng.normal(size=(2000, 8)) + np.r_[4.0, np.zeros(7)]
    blob /= np.linalg.norm(blob, axis=1, keepdims=True)
    _, k, _ = _structural_clusters(blob, seed=0)
    assert tried == list(range(2, k + STRUCTURE_PATIENCE + 1))
    assert len(tried) < 19  # the exhaustive search fits K = 2..20

    tried.clear()
    centres = np.eye(12) * 3.0
    true = np.repeat(np.arange(12), 60)
    separated = centres[true] + rng.normal(0, 0.3, (true.size, 12))
    separated /= np.linalg.norm(separated, axis=1, keepdims=True)
    labels, k, _ = _structural_clusters(separated, seed=0)
    assert k == 12
    assert len(set(zip(labels.tolist(), true.tolist(), strict=True))) == 12


def test_the_scopes_of_some_episodes_are_those_of_the_whole_pool() -> None:
    """The session check asks for the structural scopes of the episodes it scores alone:
    the same as every episode's scopes at those positions, above and below the fitting
    sample's size, with empty episodes among them."""
    from sieve.stages.task_scopes import _structural_clusters, episode_vectors, structural_scopes_at

    rng = np.random.default_rng(8)
    true = np.repeat([0, 1, 2, 3], 150)
    lengths = rng.integers(1, 4, true.size)
    lengths[[5, 77, 300]] = 0
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    episode_of_row = np.repeat(np.arange(true.size), lengths)
    z = (np.eye(8)[true[episode_of_row]] * 3 + rng.normal(0, 0.4, (offsets[-1], 8))).astype(
        np.float32
    )
    positions = np.sort(rng.choice(true.size, 200, replace=False))
    for fit_rows in (10_000, 250):  # every episode fitted; a sample of 250 fitted
        whole, _, _ = _structural_clusters(episode_vectors(z, offsets), seed=3, fit_rows=fit_rows)
        got = structural_scopes_at(z, offsets, positions, seed=3, fit_rows=fit_rows)
        np.testing.assert_array_equal(got, whole[positions])
    assert len(np.unique(got)) == 4


def test_episode_vectors_sum_as_a_float64_copy_would() -> None:
    """The float32 features are summed in float64 without a float64 copy of them: the same
    bits as summing the copy."""
    from sieve.stages.task_scopes import episode_vectors

    rng = np.random.default_rng(12)
    lengths = rng.integers(0, 6, 500)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    z = (rng.normal(size=(int(offsets[-1]), 9)) * 7.3).astype(np.float32)
    has = lengths > 0
    sums = np.add.reduceat(z.astype(np.float64), offsets[:-1][has], axis=0)
    want = np.zeros((500, 9))
    want[has] = sums / np.linalg.norm(sums, axis=1, keepdims=True)
    np.testing.assert_array_equal(episode_vectors(z, offsets, block=64), want)
