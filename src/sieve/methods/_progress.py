"""SCIZOR's suboptimality filter: a self-supervised progress (time-gap) classifier.

Follows UT-Austin-RPL/SCIZOR (``curation/suboptimal_classifier`` and
``curation/video_encoding/suboptimal_hdf5.py``):

* training pairs (``Hdf5SubDataset.get_rand_dist``): a frame drawn uniformly over all frames,
  a time-gap bin drawn uniformly, a gap drawn uniformly inside the bin (capped by the
  episode's duration), the later frame clipped to the episode's end; the label is the bin
  of the realised gap, bins [0, .5], (.5, 1], (1, 2], (2, 5], (5, inf) seconds, trained with
  cross-entropy;
* scoring (``rank_prob_to_score``): for each frame t and goal time g (default 2 s) the pair
  (t, min(t + g fps, T - 1)); the predicted rank is the expected class index, the true rank
  is the gap's position inside its bin, (gap - lo) / (hi - lo) + bin - 0.5, clipped to
  [0, n_bins - 1]; the frame's raw score is (true - predicted) / max(gap in frames, 1),
  clipped to [0, 1] (positive when the predicted progress lags the true elapsed time);
  then a trailing mean over g fps frames and a backward discounted sum with factor
  gamma^(1/fps), gamma = 0.5;
* thresholding (SCIZOR's robomimic loader, ``compute_subop_thres_and_stepbias``): each
  frame's score is mixed with its episode's mean (mix 0.5), and frames above the dataset's
  70.7th percentile are suboptimal.

Adapted: the classifier sees the two frames' feature vectors (standardised state, optionally
a downsampled camera frame) through an MLP on [x_t, x_t', x_t' - x_t]; the original encodes
the two camera images with a frozen DINOv2 and 6 self-attention blocks. The original's
backward sum stops one frame short of the first frame; ours covers every frame.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__: list[str] = []

log = logging.getLogger(__name__)

TIME_BINS: tuple[tuple[float, float], ...] = (
    (0.0, 0.5),
    (0.5, 1.0),
    (1.0, 2.0),
    (2.0, 5.0),
    (5.0, 10000.0),
)


def sample_pairs(
    lengths: np.ndarray,
    fps: float,
    bins: Sequence[tuple[float, float]],
    size: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random training pairs: ``(episode_position, t0, t1, class)`` arrays of ``size``."""
    lengths = np.asarray(lengths, dtype=np.int64)
    frame = rng.integers(0, int(lengths.sum()), size=size)
    ep = np.searchsorted(np.cumsum(lengths), frame, side="right")
    T = lengths[ep]
    b = rng.integers(0, len(bins), size=size)
    lo = np.array([bins[i][0] for i in b])
    hi = np.array([bins[i][1] for i in b])
    alpha = rng.random(size)
    t = lo * alpha + np.minimum(hi, T / fps) * (1.0 - alpha)
    dist = np.round(t * fps).astype(np.int64)
    t0 = (rng.random(size) * np.maximum(1, T - 1 - dist)).astype(np.int64)
    t1 = np.minimum(t0 + dist, T - 1)
    gap = (t1 - t0) / fps
    edges = np.array([hi for _, hi in bins[:-1]])
    cls = np.searchsorted(edges, gap, side="left")  # edges[i-1] < gap <= edges[i]
    return ep, t0, t1, cls


def _pair_input(torch: Any, x: Any, i: Any, j: Any) -> Any:
    a, b = x[i], x[j]
    return torch.cat([a, b, b - a], dim=1)


def build_model(torch: Any, d: int, hidden: Sequence[int], n_bins: int) -> Any:
    layers: list[Any] = []
    sizes = [3 * d, *hidden]
    for a, b in itertools.pairwise(sizes):
        layers += [torch.nn.Linear(a, b), torch.nn.ReLU()]
    layers.append(torch.nn.Linear(sizes[-1], n_bins))
    return torch.nn.Sequential(*layers)


def train_progress_model(
    x: np.ndarray,
    lengths: np.ndarray,
    fps: float,
    *,
    bins: Sequence[tuple[float, float]],
    hidden: Sequence[int],
    steps: int,
    batch_size: int,
    lr: float,
    weight_decay: float,
    rng: np.random.Generator,
) -> Any:
    """Train the gap classifier on frame features ``x`` (frame-major over episodes)."""
    import torch

    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    xt = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    model = build_model(torch, x.shape[1], hidden, len(bins))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=lr, total_steps=max(steps, 2), pct_start=0.1
    )
    loss_fn = torch.nn.CrossEntropyLoss()
    for step in range(steps):
        ep, t0, t1, cls = sample_pairs(lengths, fps, bins, batch_size, rng)
        i = torch.from_numpy(starts[ep] + t0)
        j = torch.from_numpy(starts[ep] + t1)
        logits = model(_pair_input(torch, xt, i, j))
        loss = loss_fn(logits, torch.from_numpy(cls))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if log.isEnabledFor(logging.DEBUG) and (step + 1) % max(1, steps // 4) == 0:
            log.debug("progress model step %d/%d: loss %.4f", step + 1, steps, loss.item())
    model.eval()
    return model


def _true_rank(gap_s: np.ndarray, bins: Sequence[tuple[float, float]]) -> np.ndarray:
    lo = np.array([b[0] for b in bins])
    hi = np.array([b[1] for b in bins])
    idx = np.clip(np.searchsorted(lo, gap_s, side="right") - 1, 0, len(bins) - 1)
    r = (gap_s - lo[idx]) / (hi[idx] - lo[idx]) + idx - 0.5
    out: np.ndarray = np.clip(r, 0.0, len(bins) - 1)
    return out


def episode_subop_scores(
    model: Any,
    x: np.ndarray,
    lengths: np.ndarray,
    fps: float,
    *,
    bins: Sequence[tuple[float, float]],
    goal_times: Sequence[float],
    gamma: float,
) -> np.ndarray:
    """Per-frame suboptimality scores (before thresholding), frame-major over episodes."""
    import torch

    xt = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    out = np.zeros(int(np.sum(lengths)), dtype=np.float64)
    classes = np.arange(len(bins), dtype=np.float64)
    start = 0
    disc = gamma ** (1.0 / fps)
    with torch.no_grad():
        for T in np.asarray(lengths).tolist():
            t = np.arange(T)
            per_goal = []
            for g in goal_times:
                gd = int(g * fps)
                fut = np.minimum(t + gd, T - 1)
                dist = fut - t
                probs = (
                    torch.softmax(
                        model(
                            _pair_input(
                                torch,
                                xt,
                                torch.from_numpy(start + t),
                                torch.from_numpy(start + fut),
                            )
                        ),
                        dim=1,
                    )
                    .numpy()
                    .astype(np.float64)
                )
                pred = probs @ classes
                raw = np.clip((_true_rank(dist / fps, bins) - pred) / np.maximum(dist, 1), 0, 1)
                w = max(1, gd)
                csum = np.concatenate([[0.0], np.cumsum(raw)])
                lo = np.maximum(0, t - w + 1)
                s = (csum[t + 1] - csum[lo]) / (t + 1 - lo)
                for k in range(T - 1, 0, -1):
                    s[k - 1] += disc * s[k]
                per_goal.append(s)
            out[start : start + T] = np.mean(per_goal, axis=0)
            start += T
    return out


def threshold_subop(
    scores: np.ndarray, lengths: np.ndarray, *, mix_level: float, percentile: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """``(mixed score, suboptimal flag, threshold)`` per frame."""
    frame_ep = np.repeat(np.arange(len(lengths)), lengths)
    means = np.bincount(frame_ep, weights=scores, minlength=len(lengths)) / np.maximum(lengths, 1)
    mixed = mix_level * means[frame_ep] + (1.0 - mix_level) * scores
    thr = float(np.percentile(mixed, percentile * 100.0)) if len(mixed) else 0.0
    return mixed, mixed > thr, thr
