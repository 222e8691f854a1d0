"""Task text written the way real datasets write it (for the benchmark's pools).

A scripted pool has one clean instruction per task. Real annotations do not: the LeRobot
conversion of BridgeData V2 has 22,199 task strings for 50,415 episodes, collected
datasets have paraphrases, typos, casing and trailing punctuation, and Open X-Embodiment
episodes often carry an empty instruction. :class:`TaskTextStyle` reproduces those
shapes, deterministically from a seed, while the benchmark's policy still receives the
true task (from the hidden labels):

``clean``
    the task's one instruction (:func:`sieve.sim.metaworld_env.task_text`);
``paraphrase``
    one of a handful of phrasings per task, with casing and punctuation varied;
``per-episode``
    a phrasing plus scene details (where, which object, when), so that almost every
    episode carries a string of its own, as in BridgeData's conversion.

``empty_fraction`` of the episodes get an empty string, whatever the style.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

from sieve.errors import ConfigError

__all__ = ["STYLES", "TaskTextStyle"]

STYLES = ("clean", "paraphrase", "per-episode")

_OPENERS = ("", "please ", "now ", "robot, ", "can you ", "go and ")
_ENDINGS = ("", ".", "!", " please", " now", " ...")
_PLACES = (
    "on the left side of the table",
    "near the back edge",
    "in front of the robot",
    "close to the right corner",
    "in the middle of the workspace",
    "next to the wall",
    "by the blue mark",
    "a little to the left",
)
_DETAILS = (
    "slowly",
    "carefully",
    "with one motion",
    "after the reset",
    "from the start pose",
    "while avoiding the edge",
    "using the gripper",
    "in one try",
)


def _pick(options: tuple[str, ...], *key: object) -> str:
    digest = hashlib.sha256("\x1f".join(map(str, key)).encode()).digest()
    return options[int.from_bytes(digest[:8], "little") % len(options)]


def _unit(*key: object) -> float:
    digest = hashlib.sha256("\x1f".join(map(str, key)).encode()).digest()
    return int.from_bytes(digest[:8], "little") / 2**64


@dataclass(frozen=True)
class TaskTextStyle:
    """How episodes' task strings are written (see the module docstring)."""

    style: str = "clean"
    empty_fraction: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.style not in STYLES:
            raise ConfigError(f"task text style must be one of {STYLES}, got {self.style!r}")
        if not 0.0 <= self.empty_fraction < 1.0:
            raise ConfigError(f"empty_fraction must be in [0, 1), got {self.empty_fraction!r}")

    @property
    def is_clean(self) -> bool:
        return self.style == "clean" and self.empty_fraction == 0.0

    def text(self, instruction: str, episode: int) -> str:
        """The task string episode ``episode`` of a task whose instruction is ``instruction``."""
        if self.empty_fraction > 0 and _unit(self.seed, "empty", episode) < self.empty_fraction:
            return ""
        if self.style == "clean":
            return instruction
        variant = int(_unit(self.seed, "variant", instruction, episode) * 4)
        words = instruction.split()
        if variant == 1 and len(words) > 1:
            words = [words[0], "the", *words[1:]]
        elif variant == 2:
            words = [w.capitalize() if i == 0 else w for i, w in enumerate(words)]
        elif variant == 3:
            words = [w.upper() if i == len(words) - 1 else w for i, w in enumerate(words)]
        text = (
            _pick(_OPENERS, self.seed, "open", instruction, episode)
            + " ".join(words)
            + _pick(_ENDINGS, self.seed, "end", instruction, episode)
        )
        if self.style == "per-episode":
            place = _pick(_PLACES, self.seed, "place", episode)
            detail = _pick(_DETAILS, self.seed, "detail", episode)
            text = f"{text.rstrip('.!')} {place}, {detail} (take {episode % 97})"
        return text
