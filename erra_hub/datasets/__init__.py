"""The ERRA datasets in LeRobot format: ``<ns>/erra-coarse-pairs`` and ``<ns>/erra-rollouts``.

- ``features``: the feature specs of both datasets (depth as uint16 mm ``image``, string labels).
- ``recorder``: one oracle episode (``erra_hub.envs.oracle.run_oracle_episode``) as LeRobot frames.
- ``spec``: what a run produces (``GenerationSpec``), its parts and shards, the output layout.
- ``parts``: a worker writes one part into its own small dataset(s), committed by an atomic rename.
- ``merge``: LeRobot's ``aggregate_datasets`` over the parts, the episode ledger, the checks.
- ``cards``: the ``dataset_cards/`` templates rendered into each dataset's ``README.md``.
- ``generate``: the ``erra-generate`` engine (workers, progress, resume, shards).

Importing this package loads nothing heavy; LeRobot and PyBullet load in the modules that need them.
"""
