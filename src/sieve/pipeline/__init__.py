"""A SIEVE selection run: its configuration, its variants and the run itself.

``config`` (:class:`SelectConfig`, budgets), ``variants`` (the one table of SIEVE variants
and their options, read by the CLI, the registry, the benchmark and the help), ``run``
(the stages called in order, one function each, into a :class:`SelectionRun`) and
``memory`` (process-wide memory advice for the large array passes).
"""
