"""A controlled mix of demonstration quality for the Meta-World generator.

Real teleoperated datasets hold more than clean demonstrations: shaky hands, slow or
hesitant operators, repeated takes of the same scene, aborted or failed attempts,
accidental gripper presses, sub-tasks done in the wrong order. Each label below turns the
scripted expert into one such operator by changing the actions it executes (never the
observations), so the hidden label is known exactly:

=================  ===================================================================
``clean``          the expert as it is
``noisy``          i.i.d. Gaussian noise (``noise_sigma``) on the xyz action every step
``slow``           xyz actions scaled by a factor in ``slow_scale`` (the closed-loop
                   expert still gets there, in more steps)
``hesitant``       pauses (no motion) and back-and-forth moves (reversing the last
                   motion) of ``pause_steps`` steps: the first within steps 5-29, then
                   each further one started with ``pause_rate`` per step
``near-duplicate`` the layout of an earlier episode of the same task, replayed with a
                   tiny noise (``duplicate_sigma``)
``failed``         the attempt breaks off during the carry: ``abort`` ends the
                   recording holding the object, ``drop`` lets go and lifts away
``gripper-flip``   ``flip_count`` spurious gripper toggles, each held ``flip_steps``
``wrong-order``    the hand first goes to the goal and closes/opens the gripper there
                   (a "place" before the "pick"), then does the task
=================  ===================================================================

Everything random is drawn from the ``numpy.random.Generator`` an episode is given, so an
episode is a pure function of its seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sieve.errors import ConfigError
from sieve.sim.metaworld_env import release_action

__all__ = [
    "LABELS",
    "BreakOff",
    "Corruption",
    "EpisodePlan",
    "GaussianNoise",
    "GripperFlip",
    "Hesitant",
    "QualityMix",
    "Slow",
    "WrongOrder",
    "assign_labels",
    "parse_mix",
]

LABELS: tuple[str, ...] = (
    "clean",
    "noisy",
    "slow",
    "hesitant",
    "near-duplicate",
    "failed",
    "gripper-flip",
    "wrong-order",
)

_FAILED_MODES = ("abort", "drop")


def _check_range(name: str, value: tuple[float, float], lo: float, hi: float) -> None:
    a, b = value
    if not (lo <= a <= b <= hi):
        raise ConfigError(
            f"{name} must be (low, high) with {lo} <= low <= high <= {hi}, got {value!r}"
        )


@dataclass(frozen=True)
class QualityMix:
    """Fractions of each quality label and the parameters of each corruption."""

    fractions: dict[str, float] = field(default_factory=lambda: {"clean": 1.0})
    """Share of episodes per label (see :data:`LABELS`); must sum to 1."""
    noise_sigma: float = 0.3
    """noisy: standard deviation of the Gaussian noise on the xyz action (action units)."""
    noise_gripper: bool = False
    """noisy: also perturb the gripper effort."""
    slow_scale: tuple[float, float] = (0.25, 0.5)
    """slow: xyz actions are multiplied by a factor drawn uniformly from this range."""
    pause_rate: float = 0.04
    """hesitant: probability per step of starting a hesitation."""
    pause_steps: tuple[int, int] = (5, 15)
    """hesitant: length of one hesitation in steps (inclusive range)."""
    backtrack_prob: float = 0.4
    """hesitant: share of hesitations that move back instead of pausing."""
    duplicate_sigma: float = 0.02
    """near-duplicate: noise of the replay of the earlier episode's layout."""
    failed_modes: tuple[str, ...] = _FAILED_MODES
    """failed: how attempts fail ("abort": recording stops; "drop": object let go)."""
    failed_at: tuple[float, float] = (0.2, 0.7)
    """failed: where in the clean carry (grasp -> success) the attempt breaks off."""
    flip_count: tuple[int, int] = (1, 3)
    """gripper-flip: number of spurious toggles (inclusive range)."""
    flip_steps: tuple[int, int] = (6, 12)
    """gripper-flip: steps each toggle is held (>= 5 so segmentation sees it)."""
    wrong_order_steps: tuple[int, int] = (15, 30)
    """wrong-order: steps spent moving to the goal before the task starts."""
    release_steps: int = 15
    """Scripted release after success (and after a "drop"): open, then lift away."""

    def __post_init__(self) -> None:
        if not self.fractions:
            raise ConfigError("fractions must name at least one quality label")
        unknown = sorted(set(self.fractions) - set(LABELS))
        if unknown:
            raise ConfigError(f"unknown quality label(s) {unknown}; known: {', '.join(LABELS)}")
        bad = {k: v for k, v in self.fractions.items() if not (v >= 0 and math.isfinite(v))}
        if bad:
            raise ConfigError(f"fractions must be finite and >= 0, got {bad}")
        total = sum(self.fractions.values())
        if abs(total - 1.0) > 1e-6:
            raise ConfigError(f"fractions must sum to 1, got {total:.6g} from {self.fractions}")
        if self.fractions.get("near-duplicate", 0) > 0 and all(
            v == 0 for k, v in self.fractions.items() if k != "near-duplicate"
        ):
            raise ConfigError("near-duplicate episodes need at least one other label to copy")
        if not (self.noise_sigma >= 0 and math.isfinite(self.noise_sigma)):
            raise ConfigError(f"noise_sigma must be >= 0, got {self.noise_sigma!r}")
        if not (self.duplicate_sigma >= 0 and math.isfinite(self.duplicate_sigma)):
            raise ConfigError(f"duplicate_sigma must be >= 0, got {self.duplicate_sigma!r}")
        _check_range("slow_scale", self.slow_scale, 0.01, 1.0)
        _check_range("failed_at", self.failed_at, 0.0, 1.0)
        _check_range("pause_steps", self.pause_steps, 1, 1000)
        _check_range("flip_count", self.flip_count, 1, 100)
        _check_range("flip_steps", self.flip_steps, 1, 1000)
        _check_range("wrong_order_steps", self.wrong_order_steps, 1, 1000)
        if not (0 <= self.pause_rate <= 1):
            raise ConfigError(f"pause_rate must be in [0, 1], got {self.pause_rate!r}")
        if not (0 <= self.backtrack_prob <= 1):
            raise ConfigError(f"backtrack_prob must be in [0, 1], got {self.backtrack_prob!r}")
        if not self.failed_modes or set(self.failed_modes) - set(_FAILED_MODES):
            raise ConfigError(
                f"failed_modes must be a non-empty subset of {_FAILED_MODES}, "
                f"got {self.failed_modes!r}"
            )
        if self.release_steps < 0:
            raise ConfigError(f"release_steps must be >= 0, got {self.release_steps}")

    @property
    def labels(self) -> list[str]:
        """Labels with a positive share, in :data:`LABELS` order."""
        return [k for k in LABELS if self.fractions.get(k, 0) > 0]

    def counts(self, n: int) -> dict[str, int]:
        """Exact episode counts per label for ``n`` episodes (largest remainder)."""
        labels = self.labels
        raw = np.array([self.fractions[k] * n for k in labels])
        base = np.floor(raw).astype(int)
        order = np.argsort(-(raw - base), kind="stable")
        base[order[: n - int(base.sum())]] += 1
        return {k: int(c) for k, c in zip(labels, base, strict=True)}

    def needs_plan(self, label: str) -> bool:
        """Whether ``label``'s corruption is timed on a clean run of the same layout."""
        return label in ("failed", "gripper-flip")

    def make_corruption(
        self, label: str, rng: np.random.Generator, plan: EpisodePlan | None = None
    ) -> Corruption | None:
        """The corruption of one episode with this label (``None`` for clean)."""
        if label == "clean":
            return None
        if label == "noisy":
            return GaussianNoise(self.noise_sigma, gripper=self.noise_gripper, label="noisy")
        if label == "near-duplicate":
            return GaussianNoise(self.duplicate_sigma, gripper=False, label="near-duplicate")
        if label == "slow":
            return Slow(float(rng.uniform(*self.slow_scale)))
        if label == "hesitant":
            return Hesitant(self.pause_rate, self.pause_steps, self.backtrack_prob)
        if label == "wrong-order":
            return WrongOrder(
                int(rng.integers(self.wrong_order_steps[0], self.wrong_order_steps[1] + 1))
            )
        if plan is None:
            raise ConfigError(f"the {label!r} corruption needs the clean plan of its layout")
        if label == "failed":
            mode = str(rng.choice(list(self.failed_modes)))
            g = plan.grasp_step if plan.grasp_step is not None else 0
            s = plan.success_step if plan.success_step is not None else plan.length
            at = g + float(rng.uniform(*self.failed_at)) * max(s - g, 1)
            return BreakOff(mode, max(round(at), 1), self.release_steps)
        if label == "gripper-flip":
            n = int(rng.integers(self.flip_count[0], self.flip_count[1] + 1))
            horizon = max(plan.success_step or plan.length, 10)
            starts = np.sort(
                rng.choice(np.arange(2, horizon), size=min(n, horizon - 2), replace=False)
            )
            durations = rng.integers(self.flip_steps[0], self.flip_steps[1] + 1, size=len(starts))
            # toggles never overlap: each starts at least 5 steps after the last one ended
            spaced: list[int] = []
            for s0 in starts:
                prev_end = spaced[-1] + int(durations[len(spaced) - 1]) + 5 if spaced else 0
                spaced.append(max(int(s0), prev_end))
            return GripperFlip(spaced, [int(d) for d in durations])
        raise ConfigError(f"unknown quality label {label!r}")


def parse_mix(text: str) -> dict[str, float]:
    """Parse ``"clean=0.5,noisy=0.2,..."`` into fractions (normalised if they sum to ~1)."""
    out: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        name, sep, value = part.partition("=")
        if not sep:
            raise ConfigError(f"--mix entry {part!r} must look like label=fraction")
        label = name.strip()
        if label in out:
            raise ConfigError(
                f"--mix names {label!r} twice; give each label once (e.g. --mix"
                " clean=0.6,noisy=0.4)"
            )
        try:
            out[label] = float(value)
        except ValueError:
            raise ConfigError(f"--mix entry {part!r}: {value!r} is not a number") from None
    if not out:
        raise ConfigError("--mix is empty; e.g. --mix clean=0.6,noisy=0.2,slow=0.2")
    return out


def assign_labels(mix: QualityMix, n: int, rng: np.random.Generator) -> list[str]:
    """Exact-count labels for ``n`` episodes in random order, arranged so that a clean
    episode (if the mix has any) comes before the first near-duplicate, which copies it."""
    labels = [k for k, c in mix.counts(n).items() for _ in range(c)]
    order = rng.permutation(len(labels))
    out = [labels[i] for i in order]
    if "near-duplicate" in out:
        # near-duplicates copy a clean episode where the mix has one (else any other label)
        want = "clean" if "clean" in out else next(x for x in out if x != "near-duplicate")
        first_dup, first_src = out.index("near-duplicate"), out.index(want)
        if first_src > first_dup:
            out.insert(first_dup, out.pop(first_src))
    return out


@dataclass
class EpisodePlan:
    """Timeline of the clean expert on one layout (what some corruptions are timed on)."""

    length: int
    grasp_step: int | None
    """First step whose gripper effort closes (> 0.3)."""
    success_step: int | None


class Corruption:
    """Base class: ``reset(rng)`` once, then ``__call__(t, obs, action)`` per step."""

    label = "corrupt"

    def reset(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def __call__(self, t: int, obs: np.ndarray, action: np.ndarray) -> np.ndarray | None:
        raise NotImplementedError

    def params(self) -> dict[str, Any]:
        """JSON-able description (stored in the sidecar)."""
        return {}


class GaussianNoise(Corruption):
    def __init__(self, sigma: float, *, gripper: bool = False, label: str = "noisy") -> None:
        self.sigma = float(sigma)
        self.gripper = gripper
        self.label = label

    def __call__(self, t: int, obs: np.ndarray, action: np.ndarray) -> np.ndarray | None:
        out = np.array(action, np.float64)
        k = 4 if self.gripper else 3
        out[:k] += self.rng.normal(0.0, self.sigma, size=k)
        return out

    def params(self) -> dict[str, Any]:
        return {"sigma": self.sigma, "gripper": self.gripper}


class Slow(Corruption):
    label = "slow"

    def __init__(self, scale: float) -> None:
        self.scale = float(scale)

    def __call__(self, t: int, obs: np.ndarray, action: np.ndarray) -> np.ndarray | None:
        out = np.array(action, np.float64)
        out[:3] *= self.scale
        return out

    def params(self) -> dict[str, Any]:
        return {"scale": self.scale}


class Hesitant(Corruption):
    label = "hesitant"

    def __init__(self, rate: float, steps: tuple[int, int], backtrack_prob: float) -> None:
        self.rate, self.steps, self.backtrack_prob = float(rate), steps, float(backtrack_prob)

    def reset(self, rng: np.random.Generator) -> None:
        super().reset(rng)
        # the first hesitation is scheduled early, so every hesitant episode hesitates
        self._first = int(rng.integers(5, 30))
        self._left = 0
        self._mode = "pause"
        self._last = np.zeros(4)
        self._held = np.zeros(4)
        self.pauses = 0
        self.backtracks = 0

    def __call__(self, t: int, obs: np.ndarray, action: np.ndarray) -> np.ndarray | None:
        start = t == self._first or (t > self._first and self.rng.random() < self.rate)
        if self._left == 0 and start:
            self._left = int(self.rng.integers(self.steps[0], self.steps[1] + 1))
            self._mode = "back" if self.rng.random() < self.backtrack_prob else "pause"
            self._held = self._last.copy()
            if self._mode == "back":
                self.backtracks += 1
            else:
                self.pauses += 1
        if self._left > 0:
            self._left -= 1
            out = np.array(self._held)
            out[:3] = -0.5 * self._held[:3] if self._mode == "back" else 0.0
            # the gripper stays as it was when the hesitation began
        else:
            out = np.array(action, np.float64)
        self._last = out
        return out

    def params(self) -> dict[str, Any]:
        return {"rate": self.rate, "pauses": self.pauses, "backtracks": self.backtracks}


class GripperFlip(Corruption):
    label = "gripper-flip"

    def __init__(self, starts: list[int], durations: list[int]) -> None:
        self.starts, self.durations = starts, durations

    def __call__(self, t: int, obs: np.ndarray, action: np.ndarray) -> np.ndarray | None:
        out = np.array(action, np.float64)
        for s, d in zip(self.starts, self.durations, strict=True):
            if s <= t < s + d:
                out[3] = -1.0 if action[3] > 0.3 else 1.0
        return out

    def params(self) -> dict[str, Any]:
        return {"starts": self.starts, "durations": self.durations}


class BreakOff(Corruption):
    """A failed attempt: at step ``at`` the recording stops ("abort") or the gripper lets
    go and lifts away for ``release_steps`` steps before it stops ("drop")."""

    label = "failed"

    def __init__(self, mode: str, at: int, release_steps: int) -> None:
        self.mode, self.at, self.release_steps = mode, int(at), int(release_steps)

    def __call__(self, t: int, obs: np.ndarray, action: np.ndarray) -> np.ndarray | None:
        if t < self.at:
            return action
        k = t - self.at
        if self.mode == "abort" or k >= max(self.release_steps, 1):
            return None
        return release_action(k)

    def params(self) -> dict[str, Any]:
        return {"mode": self.mode, "at": self.at}


class WrongOrder(Corruption):
    """Goes to the goal first and 'places' there (gripper closes, then opens), then the task."""

    label = "wrong-order"
    _CLOSE, _OPEN = 8, 6

    def __init__(self, steps: int) -> None:
        self.steps = int(steps)

    def __call__(self, t: int, obs: np.ndarray, action: np.ndarray) -> np.ndarray | None:
        if t < self.steps:
            target = np.array(obs[36:39], np.float64)
            target[2] = max(target[2] + 0.05, 0.15)
            xyz = np.clip(10.0 * (target - obs[0:3]), -1.0, 1.0)
            return np.array([*xyz, -1.0])
        if t < self.steps + self._CLOSE:
            return np.array([0.0, 0.0, 0.0, 1.0])
        if t < self.steps + self._CLOSE + self._OPEN:
            return np.array([0.0, 0.0, 0.3, -1.0])
        return action

    def params(self) -> dict[str, Any]:
        return {"goal_steps": self.steps}
