"""Meshes as files: reading and writing with pymeshlab (all-or-nothing outputs), cleaning,
texture files, the Hausdorff distance."""
