"""A state-based behaviour-cloning policy: an MLP from (state, task one-hot) to action.

This is the benchmark's stand-in for a VLA: small enough to train on CPU in seconds, and
sensitive to the quality of its demonstrations, which is what a selection method changes.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sieve._deps import require
from sieve.errors import SieveError

__all__ = ["BCPolicy", "DemoArrays", "train_bc_policy"]

logger = logging.getLogger(__name__)


@dataclass
class DemoArrays:
    """Frame-level training data: states (n, S), task ids (n,), actions (n, A)."""

    states: np.ndarray
    task_ids: np.ndarray
    actions: np.ndarray
    num_tasks: int


class PolicyCacheError(SieveError):
    """A cached policy that cannot be loaded safely (retrain it)."""


class BCPolicy:
    """An MLP policy with input normalisation; call it as ``policy(state, task_id) -> action``."""

    def __init__(self, net: Any, *, state_mean: np.ndarray, state_std: np.ndarray, num_tasks: int):
        self.net = net
        self.state_mean = state_mean.astype(np.float32)
        self.state_std = state_std.astype(np.float32)
        self.num_tasks = num_tasks

    def _inputs(self, states: np.ndarray, task_ids: np.ndarray) -> np.ndarray:
        x = (np.asarray(states, np.float32) - self.state_mean) / self.state_std
        onehot = np.zeros((len(x), self.num_tasks), np.float32)
        onehot[np.arange(len(x)), np.asarray(task_ids, np.int64)] = 1.0
        return np.concatenate([x, onehot], axis=1)

    def act(self, state: np.ndarray, task_id: int) -> np.ndarray:
        torch = require("torch", extra="bench", purpose="the Meta-World benchmark")
        x = self._inputs(state[None, :], np.array([task_id]))
        with torch.no_grad():
            out: np.ndarray = self.net(torch.from_numpy(x))[0].numpy()
        return np.asarray(np.clip(out, -1.0, 1.0), dtype=np.float32)

    def save(self, path: Path) -> None:
        torch = require("torch", extra="bench", purpose="the Meta-World benchmark")
        from sieve.io.atomic import atomic_path

        blob = {
            "state_dict": self.net.state_dict(),
            # plain tensors, ints and lists only: the cache loads with weights_only=True
            "state_mean": torch.from_numpy(np.asarray(self.state_mean, dtype=np.float32)),
            "state_std": torch.from_numpy(np.asarray(self.state_std, dtype=np.float32)),
            "num_tasks": int(self.num_tasks),
            "hidden": [int(m.out_features) for m in self.net if hasattr(m, "out_features")][:-1],
        }
        with atomic_path(path) as tmp:
            torch.save(blob, tmp)

    @classmethod
    def load(cls, path: Path) -> BCPolicy:
        torch = require("torch", extra="bench", purpose="the Meta-World benchmark")
        # weights_only: a cache folder copied from elsewhere cannot run code when loaded
        try:
            blob = torch.load(path, weights_only=True, map_location="cpu")
        except Exception as exc:  # an older cache (numpy arrays inside) or a foreign file
            raise PolicyCacheError(
                f"policy cache {path} is not a plain-tensor checkpoint ({type(exc).__name__});"
                " delete it to retrain that policy"
            ) from exc
        blob["state_mean"] = np.asarray(blob["state_mean"], dtype=np.float32)
        blob["state_std"] = np.asarray(blob["state_std"], dtype=np.float32)
        in_dim = len(blob["state_mean"]) + blob["num_tasks"]
        out_dim = next(reversed(blob["state_dict"].values())).shape[0]
        net = _mlp(in_dim, out_dim, blob["hidden"])
        net.load_state_dict(blob["state_dict"])
        net.eval()
        return cls(
            net,
            state_mean=blob["state_mean"],
            state_std=blob["state_std"],
            num_tasks=blob["num_tasks"],
        )


def _mlp(in_dim: int, out_dim: int, hidden: Sequence[int]) -> Any:
    torch = require("torch", extra="bench", purpose="the Meta-World benchmark")
    layers: list[Any] = []
    prev = in_dim
    for width in hidden:
        layers += [torch.nn.Linear(prev, width), torch.nn.ReLU()]
        prev = width
    layers.append(torch.nn.Linear(prev, out_dim))
    return torch.nn.Sequential(*layers)


def train_bc_policy(
    demos: DemoArrays,
    *,
    steps: int,
    batch_size: int = 256,
    lr: float = 1e-3,
    hidden: Sequence[int] = (256, 256),
    weight_decay: float = 0.0,
    seed: int = 0,
    lr_schedule: str = "constant",
) -> BCPolicy:
    """Fit the MLP by mean-squared error on (state, task) -> action for ``steps`` steps.

    Deterministic for a seed: torch's generator is seeded and batches are drawn with a
    numpy Generator.
    """
    torch = require("torch", extra="bench", purpose="the Meta-World benchmark")
    if len(demos.states) == 0:
        raise ValueError("no training frames: the selected subset is empty")
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    mean = demos.states.mean(axis=0)
    std = demos.states.std(axis=0)
    std = np.where(std < 1e-6, 1.0, std)
    net = _mlp(demos.states.shape[1] + demos.num_tasks, demos.actions.shape[1], hidden)
    policy = BCPolicy(net, state_mean=mean, state_std=std, num_tasks=demos.num_tasks)
    inputs = torch.from_numpy(policy._inputs(demos.states, demos.task_ids))
    targets = torch.from_numpy(np.asarray(demos.actions, np.float32))
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    # "cosine": the learning rate decays to 0 over the run, so that the final weights
    # settle instead of stopping wherever the last constant-rate step left them
    sched = (
        torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, steps))
        if lr_schedule == "cosine"
        else None
    )
    n = len(inputs)
    net.train()
    for step in range(steps):
        idx = torch.from_numpy(rng.integers(0, n, size=min(batch_size, n)))
        loss = torch.nn.functional.mse_loss(net(inputs[idx]), targets[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
        if sched is not None:
            sched.step()
        if step % 1000 == 0:
            logger.debug("bc step %d loss %.4f", step, float(loss.detach()))
    net.eval()
    return policy
