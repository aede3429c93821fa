"""The MeshLab edge: the ``MeshSet`` subclass, its filter registry and filter scripts (.mlx)."""
