"""Meta-World demonstrations: environments and experts, a controlled quality mix, and a
generator that writes them as a LeRobot v3.0 dataset with a hidden-label sidecar.

Submodules: :mod:`sieve.sim.metaworld_env` (``make_env``, ``expert_policy``, ``rollout``),
:mod:`sieve.sim.quality` (``QualityMix`` and the corruptions), :mod:`sieve.sim.generate`
(``generate_metaworld_dataset``, ``load_labels``). They need ``pip install 'sieve-vla[sim]'``.
"""
