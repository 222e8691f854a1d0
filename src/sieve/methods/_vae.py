"""A small beta-VAE in torch, used by DemInf to embed states and actions.

Follows the structure of jhejna/demonstration-information (``openx/algs/beta_vae.py``):
an MLP trunk (ReLU, last hidden layer activated) followed by one linear layer producing the
mean and log-variance of a diagonal Gaussian; an MLP decoder with a linear output layer; the
loss is the summed squared reconstruction error plus ``beta`` times the KL divergence to a
standard normal, both averaged over the batch. The embedding used downstream is the mean.
Written here from that description in torch (the original is JAX/flax).
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__: list[str] = []

log = logging.getLogger(__name__)


def _mlp(torch: Any, sizes: Sequence[int]) -> Any:
    layers: list[Any] = []
    for a, b in itertools.pairwise(sizes):
        lin = torch.nn.Linear(a, b)
        torch.nn.init.xavier_uniform_(lin.weight)
        torch.nn.init.zeros_(lin.bias)
        layers += [lin, torch.nn.ReLU()]
    return torch.nn.Sequential(*layers)


def _linear(torch: Any, a: int, b: int) -> Any:
    lin = torch.nn.Linear(a, b)
    torch.nn.init.xavier_uniform_(lin.weight)
    torch.nn.init.zeros_(lin.bias)
    return lin


def train_beta_vae(
    x: np.ndarray,
    *,
    z_dim: int,
    beta: float,
    hidden: Sequence[int],
    steps: int,
    batch_size: int,
    lr: float,
    rng: np.random.Generator,
    generator: Any,
) -> np.ndarray:
    """Train a beta-VAE on rows of ``x`` (already normalised) and return the latent means
    of every row, float32 ``(n, z_dim)``.

    ``rng`` draws the mini-batches; ``generator`` (a ``torch.Generator``) draws the
    reparameterisation noise. Parameter initialisation uses torch's global generator, which
    the caller seeds (see ``_common.torch_seeded``)."""
    import torch

    n, d = x.shape
    enc = torch.nn.Sequential(_mlp(torch, [d, *hidden]), _linear(torch, hidden[-1], 2 * z_dim))
    dec = torch.nn.Sequential(_mlp(torch, [z_dim, *hidden]), _linear(torch, hidden[-1], d))
    params = list(enc.parameters()) + list(dec.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    xt = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    bs = min(batch_size, n)
    for step in range(steps):
        idx = torch.from_numpy(rng.integers(0, n, size=bs))
        xb = xt[idx]
        mean, logvar = enc(xb).chunk(2, dim=-1)
        z = mean + torch.exp(0.5 * logvar) * torch.randn(mean.shape, generator=generator)
        recon = ((dec(z) - xb) ** 2).sum(dim=-1).mean()
        kl = (0.5 * (torch.exp(logvar) + mean**2 - 1.0 - logvar).sum(dim=-1)).mean()
        loss = recon + beta * kl
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if log.isEnabledFor(logging.DEBUG) and (step + 1) % max(1, steps // 4) == 0:
            log.debug(
                "beta-VAE step %d/%d: recon %.4f kl %.4f",
                step + 1,
                steps,
                recon.item(),
                kl.item(),
            )
    out = np.empty((n, z_dim), dtype=np.float32)
    with torch.no_grad():
        for s in range(0, n, 8192):
            out[s : s + 8192] = enc(xt[s : s + 8192]).chunk(2, dim=-1)[0].numpy()
    return out
