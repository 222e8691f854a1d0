"""The paper's stages, in order, as functions of arrays (docs/ARCHITECTURE.md).

``gripper`` and ``segmentation`` (1. cut at gripper flips), ``reduction`` (2. PCA),
``criterion``, ``kmeans`` and ``primitives`` (3. primitives and K), ``patterns``
(4. composition patterns and transitions), ``allocation`` (5. the exposure greedy),
``within_bucket`` (6. medoid order). SIEVE+'s options beyond the paper sit beside the
stage they change: ``task_scopes`` and ``scoped_allocation`` (budget per task, guard tiers),
``episode_quality`` (degraded-episode flags), ``coverage`` (an order inside a bucket).

A stage imports other stages, :mod:`sieve.errors`, :mod:`sieve._deps` and at most the
reader protocol (:mod:`sieve.io.protocol`); never the pipeline, the CLI or a concrete reader.
"""
