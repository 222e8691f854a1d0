"""``scizor``: SCIZOR (Zhang et al., 2025) adapted to episode selection.

Reference: Y. Zhang et al., "SCIZOR: Self-Supervised Data Curation for Large-Scale
Imitation Learning" (ICRA 2026); code: github.com/UT-Austin-RPL/SCIZOR. SCIZOR removes
*frames and chunks*, not episodes, with two filters (details and provenance in
:mod:`sieve.methods._dedup` and :mod:`sieve.methods._progress`):

(a) duplicates: 2 s chunks embedded as image 0.8 / action 0.2 (each L2-normalised),
    spherical k-means, SemDeDup inside each cluster with threshold ``eps``;
(b) suboptimal frames: a self-supervised classifier of the time gap between two frames of
    one episode (bins [0,.5], (.5,1], (1,2], (2,5], (5,inf) s); frames whose predicted
    progress lags the true elapsed time score high; scores mixed 50/50 with the episode
    mean; frames above the dataset's 70.7th percentile are removed.

Episode-level adaptation (ours): a frame survives if neither filter removes it; episodes
are ranked by the fraction of their frames that survive (``score``), ties by the lower mean
suboptimality score, then the smaller episode index, and the top ``budget`` are kept. The
per-frame masks are returned as the extra table ``frame_mask`` (written as
``frame_mask.parquet``) for trainers that can drop frames instead of episodes.

What follows the original and what was adapted:

* kept: 2 s chunks, 8 frames sampled per chunk, modality weights 0.8 / 0.2, per-modality
  normalisation, spherical k-means with 100 iterations, "keep hard" ordering, the SemDeDup
  rule; the time bins, the pair sampler, cross-entropy, AdamW (weight decay 1e-3) with a
  one-cycle schedule, the rank-to-score formula with goal time 2 s and gamma 0.5, mix level
  0.5, percentile 0.707 (their robomimic configs).
* adapted: the image modality. The original embeds 8 frames with the Cosmos video
  tokenizer; without a ``camera`` option we use the standardised state at the same 8 frames
  in its place (weight 0.8), with one we use 16x16 downsampled frames (no pretrained
  network is fetched at run time). The progress classifier is an MLP on the two frames'
  features (state, plus pixels with a camera) instead of DINOv2 + attention blocks;
  2,000 steps at lr 1e-3 instead of 10,000 at 1e-4. The number of clusters defaults to
  n_chunks // 50 (at most 500, their robomimic setting) so clusters hold enough chunks for
  eps to matter; eps defaults to 0.05 (their sweep covers 0.01-0.15).
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sieve.errors import ConfigError
from sieve.methods._common import (
    EpisodeArrays,
    check_budget,
    episode_means,
    episode_table,
    read_columns,
    require_torch,
    standardize,
    top_by_keys,
    torch_seed_from,
    torch_seeded,
    with_data_columns,
)
from sieve.methods._dedup import (
    chunk_bounds,
    chunk_sample_frames,
    combine_modalities,
    semdedup,
    spherical_kmeans,
)
from sieve.methods._frames import check_camera, episode_pixels
from sieve.methods._progress import (
    TIME_BINS,
    episode_subop_scores,
    threshold_subop,
    train_progress_model,
)
from sieve.methods.base import MethodResult, SelectionInput, register_method

__all__ = ["ScizorConfig", "ScizorMethod"]

log = logging.getLogger(__name__)


@dataclass
class ScizorConfig:
    """Options of the SCIZOR baseline (``--method scizor``)."""

    state_key: str | None = None
    """Per-frame observation column; default: the first usual state name the dataset has
    (``observation.state``, ``state``, ...), as the proprio encoder chooses. It stands in
    for images without ``camera``."""
    action_key: str | None = None
    """Per-frame action column; default: ``action`` or ``actions``, ..., as the proprio
    encoder chooses."""
    camera: str | None = None
    """Use downsampled frames of this camera as the image modality (slow: decodes video)."""
    image_size: int = 16
    """Side of the downsampled frames when ``camera`` is set."""
    fps: float | None = None
    """Frame rate; default: the dataset's."""
    # --- (a) deduplication
    dedup: bool = True
    """Run the duplicate filter."""
    chunk_seconds: float = 2.0
    """Chunk duration in seconds (original: 2)."""
    image_weight: float = 0.8
    """Weight of the image (or state) modality (original: 0.8)."""
    action_weight: float = 0.2
    """Weight of the action modality (original: 0.2)."""
    standardize_actions: bool = False
    """Z-score actions before embedding (original: raw actions)."""
    n_clusters: int | None = None
    """Spherical k-means clusters; default n_chunks // 50, between 1 and 500."""
    kmeans_iters: int = 100
    """Maximum k-means iterations (original: 100)."""
    eps: float = 0.05
    """Fraction of chunks flagged as duplicates (per cluster, or overall with scope global)."""
    dedup_order: str = "hard"
    """Order inside a cluster: 'hard' (farthest from the centroid first) or 'random'."""
    dedup_scope: str = "cluster"
    """'cluster' (SemDeDup percentile per cluster) or 'global' (SCIZOR's robomimic loader)."""
    # --- (b) suboptimality
    suboptimal: bool = True
    """Run the suboptimal-frame filter."""
    hidden: tuple[int, ...] = (128, 128)
    """Hidden sizes of the progress classifier."""
    steps: int = 2000
    """Classifier training steps (original: 10,000 on GPU)."""
    batch_size: int = 256
    """Pairs per training step (original robomimic: 128)."""
    lr: float = 1e-3
    """Peak learning rate of the one-cycle schedule (original: 1e-4)."""
    weight_decay: float = 1e-3
    """AdamW weight decay (original: 1e-3)."""
    goal_times: tuple[float, ...] = (2.0,)
    """Goal gaps in seconds used for scoring (original robomimic: 2)."""
    gamma: float = 0.5
    """Discount of the backward score accumulation, per second (original: 0.5)."""
    mix_level: float = 0.5
    """Weight of the episode mean in each frame's score (original: 0.5)."""
    subop_percentile: float = 0.707
    """Frames above this quantile of the mixed score are suboptimal (original: 0.707)."""

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        self.goal_times = tuple(float(g) for g in self.goal_times)
        for name in ("image_size", "kmeans_iters", "steps", "batch_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"scizor: {name} must be a positive integer, got {value!r}")
        if self.n_clusters is not None and (
            isinstance(self.n_clusters, bool)
            or not isinstance(self.n_clusters, int)
            or self.n_clusters < 1
        ):
            raise ConfigError(
                f"scizor: n_clusters must be a positive integer, got {self.n_clusters!r}"
            )
        if self.fps is not None and not self.fps > 0:
            raise ConfigError(f"scizor: fps must be > 0, got {self.fps!r}")
        if not self.chunk_seconds > 0:
            raise ConfigError(f"scizor: chunk_seconds must be > 0, got {self.chunk_seconds!r}")
        if (
            self.image_weight < 0
            or self.action_weight < 0
            or (self.image_weight + self.action_weight <= 0)
        ):
            raise ConfigError(
                "scizor: image_weight and action_weight must be >= 0 and not both 0, got "
                f"{self.image_weight!r} and {self.action_weight!r}"
            )
        if not 0 <= self.eps < 1:
            raise ConfigError(f"scizor: eps must be in [0, 1), got {self.eps!r}")
        if self.dedup_order not in ("hard", "random"):
            raise ConfigError(
                f"scizor: dedup_order must be 'hard' or 'random', got {self.dedup_order!r}"
            )
        if self.dedup_scope not in ("cluster", "global"):
            raise ConfigError(
                f"scizor: dedup_scope must be 'cluster' or 'global', got {self.dedup_scope!r}"
            )
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"scizor: hidden must be positive layer sizes, got {self.hidden!r}")
        if not self.goal_times or min(self.goal_times) <= 0:
            raise ConfigError(
                f"scizor: goal_times must be positive seconds, got {self.goal_times!r}"
            )
        if not 0 < self.gamma <= 1:
            raise ConfigError(f"scizor: gamma must be in (0, 1], got {self.gamma!r}")
        if not 0 <= self.mix_level <= 1:
            raise ConfigError(f"scizor: mix_level must be in [0, 1], got {self.mix_level!r}")
        if not 0 < self.subop_percentile <= 1:
            raise ConfigError(
                f"scizor: subop_percentile must be in (0, 1], got {self.subop_percentile!r}"
            )
        if not (self.lr > 0 and self.weight_decay >= 0):
            raise ConfigError(
                "scizor: lr must be > 0 and weight_decay >= 0, got "
                f"{self.lr!r}, {self.weight_decay!r}"
            )
        if not (self.dedup or self.suboptimal):
            raise ConfigError("scizor: at least one of dedup and suboptimal must be enabled")


class ScizorMethod:
    """SCIZOR as a selection method; see the module docstring for the provenance."""

    name = "scizor"

    def __init__(self, config: ScizorConfig | None = None) -> None:
        self.config = config or ScizorConfig()
        # the columns asked for (None: the dataset's usual names, resolved per select)
        self._asked = (self.config.state_key, self.config.action_key)
        self.timings_: dict[str, float] = {}
        """Wall-clock seconds per stage of the last ``select`` (kept out of the result)."""

    # -- inputs ---------------------------------------------------------------------------
    def _fps(self, data: SelectionInput) -> float:
        fps = self.config.fps or (data.reader.fps if data.reader is not None else None)
        if not fps or fps <= 0:
            raise ConfigError("scizor: the dataset has no frame rate; pass the fps option")
        return float(fps)

    def _pixels(
        self, data: SelectionInput, arrays: EpisodeArrays, frames_per_ep: list[np.ndarray]
    ) -> list[np.ndarray]:
        cfg = self.config
        assert cfg.camera is not None
        reader = data.reader
        assert reader is not None  # the arrays were read from it
        return [
            episode_pixels(reader, int(ep), cfg.camera, idx, cfg.image_size)
            for ep, idx in zip(arrays.episode_indices, frames_per_ep, strict=True)
        ]

    # -- (a) ------------------------------------------------------------------------------
    def _dedup(
        self,
        data: SelectionInput,
        arrays: EpisodeArrays,
        state: np.ndarray,
        fps: float,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        cfg = self.config
        chunk_len = max(1, round(cfg.chunk_seconds * fps))
        ep_pos, c_start, c_end = chunk_bounds(arrays.lengths, chunk_len)
        sample = chunk_sample_frames(c_start, c_end)  # (n_chunks, 8) episode-relative
        glob = arrays.starts[ep_pos][:, None] + sample
        actions = arrays.columns[str(cfg.action_key)]
        if cfg.standardize_actions:
            actions = standardize(actions)
        if cfg.camera is None:
            image_like = state[glob].reshape(len(glob), -1)
        else:
            per_ep = [sample[ep_pos == i].reshape(-1) for i in range(len(arrays.lengths))]
            pix = np.concatenate(self._pixels(data, arrays, per_ep), axis=0)
            image_like = pix.reshape(len(glob), -1)
        parts = [
            (image_like, cfg.image_weight),
            (actions[glob].reshape(len(glob), -1), cfg.action_weight),
        ]
        emb = combine_modalities([p for p in parts if p[1] > 0])
        n_chunks = len(emb)
        k = cfg.n_clusters or int(min(500, max(1, n_chunks // 50)))
        labels, centers = spherical_kmeans(emb, k, niter=cfg.kmeans_iters, rng=rng)
        max_sim, dup_chunk = semdedup(
            emb,
            labels,
            centers,
            eps=cfg.eps,
            order=cfg.dedup_order,
            scope=cfg.dedup_scope,
            rng=rng,
        )
        n = int(arrays.lengths.sum())
        frame_dup = np.zeros(n, dtype=bool)
        frame_sim = np.zeros(n, dtype=np.float64)
        frame_chunk = np.zeros(n, dtype=np.int64)
        for c in range(n_chunks):
            a = arrays.starts[ep_pos[c]] + c_start[c]
            b = arrays.starts[ep_pos[c]] + c_end[c]
            frame_dup[a:b] = dup_chunk[c]
            frame_sim[a:b] = max_sim[c]
            frame_chunk[a:b] = c_start[c] // chunk_len
        info = {
            "chunk_frames": chunk_len,
            "chunks": n_chunks,
            "clusters": len(centers),
            "duplicate_chunks": int(dup_chunk.sum()),
        }
        return frame_dup, frame_sim, frame_chunk, info

    # -- (b) ------------------------------------------------------------------------------
    def _subop(
        self,
        data: SelectionInput,
        arrays: EpisodeArrays,
        state: np.ndarray,
        fps: float,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        cfg = self.config
        x = state
        if cfg.camera is not None:
            pix = self._pixels(data, arrays, [np.arange(n) for n in arrays.lengths.tolist()])
            x = np.concatenate([state, standardize(np.concatenate(pix, axis=0))], axis=1)
        with torch_seeded(torch_seed_from(rng)):
            model = train_progress_model(
                x,
                arrays.lengths,
                fps,
                bins=TIME_BINS,
                hidden=cfg.hidden,
                steps=cfg.steps,
                batch_size=cfg.batch_size,
                lr=cfg.lr,
                weight_decay=cfg.weight_decay,
                rng=rng,
            )
        raw = episode_subop_scores(
            model,
            x,
            arrays.lengths,
            fps,
            bins=TIME_BINS,
            goal_times=cfg.goal_times,
            gamma=cfg.gamma,
        )
        mixed, flag, thr = threshold_subop(
            raw, arrays.lengths, mix_level=cfg.mix_level, percentile=cfg.subop_percentile
        )
        return mixed, flag, {"subop_threshold": thr, "suboptimal_frames": int(flag.sum())}

    # -- selection ------------------------------------------------------------------------
    def select(self, data: SelectionInput, budget: int, *, seed: int) -> MethodResult:
        require_torch(self.name)
        cfg = self.config = with_data_columns(self.config, data.reader, self._asked)
        t0 = time.perf_counter()
        arrays = read_columns(data, [cfg.state_key, cfg.action_key], method=self.name)
        k = check_budget(budget, len(arrays.episode_indices), method=self.name)
        check_camera(data.reader, cfg.camera, method=self.name)
        fps = self._fps(data)
        state = standardize(arrays.columns[cfg.state_key])
        rng = np.random.default_rng(seed)
        rng_dedup, rng_subop = rng.spawn(2)
        timings: dict[str, float] = {"read": time.perf_counter() - t0}
        n = int(arrays.lengths.sum())
        info: dict[str, Any] = {}
        if cfg.dedup:
            t = time.perf_counter()
            dup, max_sim, chunk_idx, dinfo = self._dedup(data, arrays, state, fps, rng_dedup)
            info.update(dinfo)
            timings["dedup"] = time.perf_counter() - t
        else:
            dup, max_sim = np.zeros(n, bool), np.zeros(n)
            chunk_idx = np.concatenate([np.arange(m) for m in arrays.lengths.tolist()]) // max(
                1, round(cfg.chunk_seconds * fps)
            )
        if cfg.suboptimal:
            t = time.perf_counter()
            subop_score, subop, sinfo = self._subop(data, arrays, state, fps, rng_subop)
            info.update(sinfo)
            timings["suboptimal"] = time.perf_counter() - t
        else:
            subop_score, subop = np.zeros(n), np.zeros(n, bool)
        keep = ~(dup | subop)
        kept_fraction = episode_means(keep.astype(np.float64), arrays.lengths)
        subop_mean = episode_means(subop_score, arrays.lengths)
        rank, chosen = top_by_keys([kept_fraction, -subop_mean], k)
        episodes = episode_table(
            arrays.episode_indices,
            chosen,
            score=kept_fraction,
            rank=rank,
            num_frames=arrays.lengths,
            duplicate_fraction=episode_means(dup.astype(np.float64), arrays.lengths),
            suboptimal_fraction=episode_means(subop.astype(np.float64), arrays.lengths),
            suboptimal_score=subop_mean,
        )
        frame_mask = _frame_table(arrays, chunk_idx, max_sim, dup, subop_score, subop, keep)
        info = {
            "method_config": asdict(cfg),
            "scizor": {"fps": fps, **info, "kept_frames": int(keep.sum()), "frames": n},
        }
        self.timings_ = timings
        log.info("scizor: %d of %d frames survive both filters", int(keep.sum()), n)
        return MethodResult(
            selected=np.sort(arrays.episode_indices[chosen]),
            episodes=episodes,
            info=info,
            extra_tables={"frame_mask": frame_mask},
        )


def _frame_table(
    arrays: EpisodeArrays,
    chunk_idx: np.ndarray,
    max_sim: np.ndarray,
    dup: np.ndarray,
    subop_score: np.ndarray,
    subop: np.ndarray,
    keep: np.ndarray,
) -> Any:
    import pyarrow as pa

    frame_index = (
        np.concatenate([np.arange(m) for m in arrays.lengths.tolist()])
        if len(arrays.lengths)
        else np.zeros(0, np.int64)
    )
    return pa.table(
        {
            "episode_index": pa.array(np.repeat(arrays.episode_indices, arrays.lengths)),
            "frame_index": pa.array(frame_index.astype(np.int64)),
            "chunk_index": pa.array(chunk_idx.astype(np.int64)),
            "max_sim": pa.array(max_sim.astype(np.float32)),
            "duplicate": pa.array(dup),
            "suboptimal_score": pa.array(subop_score.astype(np.float32)),
            "suboptimal": pa.array(subop),
            "keep": pa.array(keep),
        }
    )


def _make_scizor(**options: Any) -> ScizorMethod:
    try:
        return ScizorMethod(ScizorConfig(**options))
    except TypeError as exc:
        fields = ", ".join(ScizorConfig.__dataclass_fields__)
        raise ConfigError(f"scizor: bad option ({exc}); options: {fields}") from None


register_method("scizor", _make_scizor)
