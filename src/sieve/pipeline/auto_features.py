"""``--proprio-features auto``: pose features, and motion where sessions show.

The proprio encoder describes a segment by absolute values (``pose``) or by values
relative to the segment's start (``motion``, unchanged by a constant offset of a joint).
``pose`` is what every stored benchmark was measured with; ``motion`` is what a recording
made in sessions needs (an idle arm resting elsewhere each day makes ``pose`` primitives
follow the session). ``auto``, the default, keeps ``pose`` and switches only where the
``session-blocks`` check (:mod:`sieve.stages.setup_warnings`) fires on its primitives:

1. encode with ``pose``, find the primitives, run the setup checks;
2. no ``session-blocks``: that is the run, exactly what ``pose`` gives;
3. ``session-blocks``: encode the same segments with ``motion``, find the primitives
   again and use those. The run records the switch once (:class:`FeatureSwitch`), with
   the normalised mutual information of the score that fired before and after; the
   motion run's own checks are the run's warnings, so a session effect that ``motion``
   does not remove keeps its warning.

:func:`choose_features` holds the decision; the pipeline (:mod:`sieve.pipeline.run`) gives
it the first run and a way to make the second.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, TypeVar

from sieve.pipeline.config import SelectConfig
from sieve.stages.setup_warnings import BlockScore, SetupChecks

__all__ = ["AUTO", "FeatureSwitch", "choose_features", "motion_config", "wants_auto"]

log = logging.getLogger(__name__)

#: The proprio encoder's ``features`` option that lets the pipeline choose.
AUTO = "auto"

_Found = TypeVar("_Found")


def wants_auto(config: SelectConfig) -> bool:
    """Whether the run encodes with the proprio encoder and leaves its features to
    ``auto`` (given as ``"auto"`` or not given at all)."""
    encode = config.encode
    return encode.encoder == "proprio" and encode.encoder_options.get("features", AUTO) == AUTO


def motion_config(config: SelectConfig) -> SelectConfig:
    """``config`` with the proprio encoder's ``motion`` features."""
    options = {**config.encode.encoder_options, "features": "motion"}
    return replace(config, encode=replace(config.encode, encoder_options=options))


@dataclass(frozen=True)
class FeatureSwitch:
    """A run that switched from ``pose`` to ``motion``, and the numbers why."""

    before: BlockScore
    """The session score that fired with ``pose``."""
    after: BlockScore | None
    """The same source's score with ``motion`` (None where it could not be computed)."""
    still_blocks: bool
    """Whether ``session-blocks`` fires with ``motion`` too."""

    def line(self) -> str:
        """One line for the summary, ``selection.json`` and the report."""
        where = (
            "contiguous blocks of episode indices"
            if self.before.source == "episode blocks"
            else f"the episodes' {self.before.source!r} field"
        )
        after = (
            "could not be scored"
            if self.after is None
            else f"NMI {self.after.nmi:.2f} against {self.after.chance:.2f} by chance"
        )
        tail = "; the primitives still follow the sessions (see the warning)"
        return (
            f"motion instead of pose (--proprio-features auto): with pose the primitives"
            f" followed {where} (NMI {self.before.nmi:.2f} against {self.before.chance:.2f}"
            f" by chance), with motion {after}{tail if self.still_blocks else ''}"
        )

    def info(self) -> dict[str, Any]:
        """The ``proprio_features`` entry of ``selection.json``."""
        return {
            "requested": AUTO,
            "used": "motion",
            "reason": "session-blocks",
            "line": self.line(),
            "pose": self.before.to_dict(),
            "motion": None if self.after is None else self.after.to_dict(),
            "still_blocks": self.still_blocks,
        }


def choose_features(
    config: SelectConfig,
    first: _Found,
    checks_of: Callable[[_Found], SetupChecks],
    with_motion: Callable[[SelectConfig], _Found],
) -> tuple[_Found, SelectConfig, FeatureSwitch | None]:
    """The run to use, its config and the switch, if any.

    ``first``: what the pose features found; ``checks_of`` gives a run's setup checks;
    ``with_motion(config)`` encodes with ``config`` (motion features) and finds the
    primitives again. Only an ``auto`` config whose first run shows ``session-blocks``
    switches; anything else is returned as it came."""
    fired = checks_of(first).session_blocks
    if not wants_auto(config) or fired is None:
        return first, config, None
    log.info(
        "proprio features: the pose primitives follow %s (NMI %.2f); encoding with motion",
        fired.source,
        fired.nmi,
    )
    motion = motion_config(config)
    second = with_motion(motion)
    checks = checks_of(second)
    switch = FeatureSwitch(
        fired, checks.session_score(fired.source), checks.session_blocks is not None
    )
    log.info("proprio features: %s", switch.line())
    return second, motion, switch
