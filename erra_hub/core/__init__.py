"""The base floor: the project's vocabulary, shared by every layer above it.

Pure Python and numpy; nothing here imports another part of ``erra_hub`` (``tests/test_layers.py``):

- ``actions``: the factorised discrete action (x, y, z, yaw, close bins) and its poses;
- ``language``: the action-language grammar (skills, templates, parsing, plans);
- ``seeds``: the one seed rule (train even, test odd);
- ``constants``: feature keys, shapes and units;
- ``camera``: the one camera model (pose, randomisation, intrinsics, pixel rays, back-projection).
"""
