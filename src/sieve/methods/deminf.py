"""``deminf``: Demonstration Information (Hejna et al., 2025), as an episode ranking.

Reference: J. Hejna et al., "Robot Data Curation with Mutual Information Estimators"
(2025); code: github.com/jhejna/demonstration-information. What the original does and what
this implementation keeps:

1. Two beta-VAEs, one on observations and one on actions (their robomimic state config,
   ``configs/quality/vae_robomimic_state.py``: latent sizes 12 and 6, beta 0.05, MLP
   trunks of 512-512 ReLU, Adam at 1e-4, batch 256, 50k steps). Kept: the model, the loss,
   beta, the latent sizes (capped at the input's dimension), batch 256.
   Adapted for CPU: hidden 128-128, 3,000 steps at lr 1e-3 (configurable). Inputs are
   z-scored per dimension (the original z-scores everything but the gripper).
   With a ``camera`` option the observation VAE also sees a 16x16 downsampled frame
   (weight 1/200 on its reconstruction, latent 16, as in their image config); their
   image branch is a ResNet-18, ours is the raw downsampled pixels.
2. The latent means of every (state, action) pair; a KSG estimate per sample in random
   batches (``ksg_estimator``: max-norm joint distance, k in {5, 6, 7} averaged, batches of
   1024, every sample scored in 4 shuffled passes). Kept as is.
3. All per-sample scores clipped to their 1st-99th percentile and z-scored, then averaged
   per episode (``estimate_quality``). Kept as is.
4. Episode selection: the ``budget`` episodes with the highest mean score (ties: smaller
   episode index). The original reports the scores and filters by them; this is the
   natural selection rule.

Seeded end to end: same data, options and seed, same scores and selection.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field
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
from sieve.methods._frames import check_camera, episode_pixels
from sieve.methods._ksg import ksg_scores
from sieve.methods._vae import train_beta_vae
from sieve.methods.base import MethodResult, SelectionInput, register_method

__all__ = ["DemInfConfig", "DemInfMethod", "deminf_frame_scores"]

log = logging.getLogger(__name__)


@dataclass
class DemInfConfig:
    """Options of the DemInf baseline (``--method deminf``)."""

    state_key: str | None = None
    """Per-frame observation column; default: the first usual state name the dataset has
    (``observation.state``, ``state``, ...), as the proprio encoder chooses."""
    action_key: str | None = None
    """Per-frame action column; default: ``action`` or ``actions``, ..., as the proprio
    encoder chooses."""
    camera: str | None = None
    """Also feed a downsampled frame of this camera to the observation VAE (slow: decodes video)."""
    image_size: int = 16
    """Side of the downsampled frame when ``camera`` is set."""
    image_weight: float = 1.0 / 200.0
    """Weight of the image reconstruction error (original: 1/200)."""
    state_z_dim: int = 12
    """Latent size of the observation VAE (original state config: 12; with images: 16)."""
    action_z_dim: int = 6
    """Latent size of the action VAE (original: 6)."""
    beta: float = 0.05
    """KL weight of both VAEs (original state config: 0.05)."""
    hidden: tuple[int, ...] = (128, 128)
    """Hidden layer sizes of encoder and decoder (original: 512, 512)."""
    vae_steps: int = 3000
    """Training steps per VAE (original: 50,000 on GPU)."""
    batch_size: int = 256
    """VAE mini-batch size (original: 256)."""
    lr: float = 1e-3
    """Adam learning rate (original: 1e-4 over 50k steps)."""
    ks: tuple[int, ...] = (5, 6, 7)
    """KSG neighbour counts, scores averaged over them (original: 5, 6, 7)."""
    ksg_batch_size: int = 1024
    """Samples per KSG batch (original: 1024)."""
    ksg_repeats: int = 4
    """Shuffled passes over the data, each sample scored once per pass (original: 4)."""
    clip_percentiles: tuple[float, float] = (1.0, 99.0)
    """Per-sample scores are clipped to these percentiles before z-scoring (original: 1, 99)."""
    _image_z_dim: int = field(default=16, repr=False)

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        self.ks = tuple(int(k) for k in self.ks)
        self.clip_percentiles = tuple(float(p) for p in self.clip_percentiles)  # type: ignore[assignment]
        for name in (
            "state_z_dim",
            "action_z_dim",
            "vae_steps",
            "batch_size",
            "ksg_batch_size",
            "ksg_repeats",
            "image_size",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"deminf: {name} must be a positive integer, got {value!r}")
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"deminf: hidden must be positive layer sizes, got {self.hidden!r}")
        if not self.ks or min(self.ks) < 1:
            raise ConfigError(f"deminf: ks must be positive neighbour counts, got {self.ks!r}")
        if self.ksg_batch_size <= max(self.ks):
            raise ConfigError(
                f"deminf: ksg_batch_size must exceed max(ks)={max(self.ks)}, "
                f"got {self.ksg_batch_size}"
            )
        if self.beta < 0 or not np.isfinite(self.beta):
            raise ConfigError(f"deminf: beta must be >= 0, got {self.beta!r}")
        if not (self.lr > 0 and np.isfinite(self.lr)):
            raise ConfigError(f"deminf: lr must be > 0, got {self.lr!r}")
        if not self.image_weight > 0:
            raise ConfigError(f"deminf: image_weight must be > 0, got {self.image_weight!r}")
        lo, hi = self.clip_percentiles
        if len(self.clip_percentiles) != 2 or not 0 <= lo < hi <= 100:
            raise ConfigError(
                f"deminf: clip_percentiles must be (lo, hi) with 0 <= lo < hi <= 100, "
                f"got {self.clip_percentiles!r}"
            )


def _normalise(scores: np.ndarray, clip: tuple[float, float]) -> np.ndarray:
    lo, hi = np.percentile(scores, clip)
    s = np.clip(scores, lo, hi)
    std = s.std()
    out: np.ndarray = (s - s.mean()) / (std if std > 0 else 1.0)
    return out


def deminf_frame_scores(
    obs: np.ndarray,
    actions: np.ndarray,
    config: DemInfConfig,
    *,
    seed: int,
    obs_z_dim: int | None = None,
) -> np.ndarray:
    """Per-frame DemInf scores (normalised, averaged over the KSG passes) of aligned
    ``obs`` ``(n, d_s)`` and ``actions`` ``(n, d_a)`` (already normalised)."""
    rng = np.random.default_rng(seed)
    n = obs.shape[0]
    if n <= max(config.ks):
        raise ConfigError(
            f"deminf: the pool has {n} frames; the KSG estimate needs more than "
            f"max(ks)={max(config.ks)}"
        )
    zs_dim = min(obs_z_dim or config.state_z_dim, obs.shape[1])
    za_dim = min(config.action_z_dim, actions.shape[1])
    latents = []
    for x, z_dim in ((obs, zs_dim), (actions, za_dim)):
        with torch_seeded(torch_seed_from(rng)) as gen:
            latents.append(
                train_beta_vae(
                    x,
                    z_dim=z_dim,
                    beta=config.beta,
                    hidden=config.hidden,
                    steps=config.vae_steps,
                    batch_size=config.batch_size,
                    lr=config.lr,
                    rng=rng,
                    generator=gen,
                )
            )
    raw = ksg_scores(
        latents[0],
        latents[1],
        ks=config.ks,
        batch_size=config.ksg_batch_size,
        repeats=config.ksg_repeats,
        rng=rng,
    )
    normed = _normalise(raw.reshape(-1), config.clip_percentiles).reshape(raw.shape)
    out: np.ndarray = normed.mean(axis=0)
    return out


class DemInfMethod:
    """DemInf as a selection method; see the module docstring for the provenance."""

    name = "deminf"

    def __init__(self, config: DemInfConfig | None = None) -> None:
        self.config = config or DemInfConfig()
        # the columns asked for (None: the dataset's usual names, resolved per select)
        self._asked = (self.config.state_key, self.config.action_key)
        self.timings_: dict[str, float] = {}
        """Wall-clock seconds per stage of the last ``select`` (not part of the result, which
        must be identical run to run)."""

    def _observations(self, data: SelectionInput, arrays: EpisodeArrays) -> tuple[np.ndarray, int]:
        cfg = self.config
        obs = standardize(arrays.columns[str(cfg.state_key)])
        if cfg.camera is None:
            return obs, cfg.state_z_dim
        check_camera(data.reader, cfg.camera, method=self.name)
        reader = data.reader
        assert reader is not None  # the arrays were read from it
        pix = [
            episode_pixels(reader, int(ep), cfg.camera, np.arange(n), cfg.image_size)
            for ep, n in zip(arrays.episode_indices, arrays.lengths, strict=True)
        ]
        pixels = standardize(np.concatenate(pix, axis=0)) * np.float32(np.sqrt(cfg.image_weight))
        return np.concatenate([obs, pixels], axis=1), cfg._image_z_dim

    def select(self, data: SelectionInput, budget: int, *, seed: int) -> MethodResult:
        require_torch(self.name)
        cfg = self.config = with_data_columns(self.config, data.reader, self._asked)
        t0 = time.perf_counter()
        arrays = read_columns(data, [cfg.state_key, cfg.action_key], method=self.name)
        k = check_budget(budget, len(arrays.episode_indices), method=self.name)
        obs, obs_z = self._observations(data, arrays)
        actions = standardize(arrays.columns[cfg.action_key])
        t_read = time.perf_counter() - t0
        frame_scores = deminf_frame_scores(obs, actions, cfg, seed=seed, obs_z_dim=obs_z)
        ep_scores = episode_means(frame_scores, arrays.lengths)
        rank, chosen = top_by_keys([ep_scores], k)
        table = episode_table(
            arrays.episode_indices,
            chosen,
            score=ep_scores,
            rank=rank,
            num_frames=arrays.lengths,
        )
        log.info("deminf: scored %d episodes (%d frames)", len(ep_scores), len(frame_scores))
        self.timings_ = {"read": t_read, "score": time.perf_counter() - t0 - t_read}
        config = {k: v for k, v in asdict(cfg).items() if not k.startswith("_")}
        info: dict[str, Any] = {"method_config": config}
        return MethodResult(
            selected=np.sort(arrays.episode_indices[chosen]), episodes=table, info=info
        )


def _make_deminf(**options: Any) -> DemInfMethod:
    try:
        return DemInfMethod(DemInfConfig(**options))
    except TypeError as exc:
        raise ConfigError(f"deminf: bad option ({exc}); options: {_public_fields()}") from None


def _public_fields() -> str:
    return ", ".join(f for f in DemInfConfig.__dataclass_fields__ if not f.startswith("_"))


register_method("deminf", _make_deminf)
