"""How often "within 0.03 of the best other method" fails by chance alone.

Issue 20's acceptance asks the recommended method to be within a margin (0.03) of the
best other selection method on every scenario. The best of several rows is a maximum of
noisy estimates, so it is biased upwards: even where no method is truly better, some
variant will often be ahead by more than the margin. For each scenario this script gives
the observed gap to the best other row (paired on the repetitions both have) and the
probability of a gap above the margin when every method's true mean equals the
recommended one's: the paired differences are centred to a mean of zero and the
repetitions resampled (bootstrap), keeping how the methods' repetitions vary together.
It also gives the probability, under the same assumption, of a lead as large as the one
observed: a small value says the best other row is probably truly ahead. With six
repetitions the bootstrap somewhat understates the spread (by a factor of about 5/6 in
variance), so both probabilities are, if anything, low.

    python research/criterion_noise.py --method sieve-plus \\
        --scenario tail research/results/metaworld_tail/results.json \\
        --scenario longtail research/results/metaworld_longtail_sqrt/results.json \\
            research/results/metaworld_longtail/results.json

Files of one scenario are merged as ``pair_results.py`` merges them (the first file that
has a method wins). The oracle and ``full`` are not selection methods and are left out.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pair_results import merged_rows

from sieve.bench.tables import repetition_averages

NOT_SELECTION = {"oracle", "full"}


@dataclass(frozen=True)
class Gap:
    """The best other method's paired lead over the recommended one, at one budget."""

    scenario: str
    budget: float
    n_others: int
    best_other: str
    lead: float
    fails: bool  # the lead is above the margin
    p_lead: float  # P(a lead this large) if no method were truly better
    p_fail: float  # P(a lead above the margin) under the same assumption

    def markdown(self) -> str:
        return (
            f"| {self.scenario} | {self.budget:g} | {self.n_others} | {self.best_other} |"
            f" {self.lead:+.3f} | {'fails' if self.fails else 'within'} | {self.p_lead:.2f} |"
            f" {self.p_fail:.2f} |"
        )


def scenario_rows(
    name: str,
    paths: list[Path],
    method: str,
    margin: float,
    draws: int,
    seed: int,
    budgets: list[float] | None = None,
) -> list[Gap]:
    """One gap per budget of ``method`` in the scenario's merged results."""
    reps = repetition_averages(merged_rows(paths))
    out = []
    for (m, budget), mine in sorted(reps.items()):
        if m != method or (budgets is not None and budget not in budgets):
            continue
        keys = sorted(mine)
        others = {
            o: v
            for (o, b), v in reps.items()
            if b == budget and o != method and o not in NOT_SELECTION and set(keys) <= set(v)
        }
        if not others:
            continue
        names = sorted(others)
        # (repetitions, methods): each other method minus ``method``, paired
        diff = np.array([[others[o][k] - mine[k] for o in names] for k in keys])
        means = diff.mean(axis=0)
        best = int(np.argmax(means))
        centred = diff - means
        rng = np.random.default_rng(seed)
        picks = rng.integers(0, len(keys), size=(draws, len(keys)))
        null_max = centred[picks].mean(axis=1).max(axis=1)
        p_fail = float((null_max > margin).mean())
        p_lead = float((null_max >= means[best]).mean())
        out.append(
            Gap(
                name,
                budget,
                len(names),
                names[best],
                float(means[best]),
                bool(means[best] > margin),
                p_lead,
                p_fail,
            )
        )
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--method",
        nargs="+",
        default=["sieve-plus"],
        help="the recommended method; with several, one table each and a summary of all",
    )
    p.add_argument(
        "--scenario",
        nargs="+",
        action="append",
        required=True,
        metavar=("NAME", "RESULTS"),
        help="a scenario's name and its results.json files (newest first)",
    )
    p.add_argument("--margin", type=float, default=0.03)
    p.add_argument(
        "--budgets", type=float, nargs="+", help="only these budgets (default: every one)"
    )
    p.add_argument("--draws", type=int, default=20000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    summary = []
    for method in args.method:
        print(
            f"| scenario | budget | other methods | best other | its lead over {method} |"
            f" within {args.margin:g}? | P(a lead this large) | P(a lead > {args.margin:g}) |"
        )
        print("|---|---|---|---|---|---|---|---|")
        expected = 0.0
        failed = real = measured = 0
        for name, *files in args.scenario:
            paths = [Path(f) for f in files]
            for gap in scenario_rows(
                name, paths, method, args.margin, args.draws, args.seed, args.budgets
            ):
                print(gap.markdown())
                measured += 1
                expected += float(f"{gap.p_fail:.2f}")  # the sum of the printed values
                failed += gap.fails
                real += gap.fails and round(gap.p_lead, 2) < 0.05  # as printed
        print()
        print(
            "Both probabilities assume no method is truly better than the recommended one"
            " (paired differences centred, repetitions resampled)."
        )
        print(
            f"Observed: {failed} scenario-budgets outside the margin; expected by chance alone"
            f" (no method truly better than {method}): {expected:.1f}."
        )
        print()
        summary.append((method, measured, failed, real, expected))
    if len(summary) > 1:
        print(
            f"| recommended method | scenario-budgets measured | outside {args.margin:g} |"
            " of them with P(a lead this large) < 0.05 | expected by chance alone |"
        )
        print("|---|---|---|---|---|")
        for method, measured, failed, real, expected in summary:
            print(f"| {method} | {measured} | {failed} | {real} | {expected:.1f} |")


if __name__ == "__main__":
    main()
