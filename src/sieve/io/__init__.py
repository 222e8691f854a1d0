"""Reading datasets and writing results (docs/ARCHITECTURE.md).

``protocol`` (what a stage may ask of a reader) at the bottom; ``lerobot/`` and ``rlds/``
implement it (and write datasets); ``hub`` and ``embedded`` resolve a repo id or the dataset
that ships with SIEVE to a folder; ``dispatch.open_dataset`` picks the reader.
``input_checks`` (episode restrictions, inputs that belong together), ``storage`` (where an
input really lives), ``output_guard`` (where a command may write), ``atomic`` (temporary
names and renames) and ``selection_files`` (``selection.json`` and its tables).
"""
