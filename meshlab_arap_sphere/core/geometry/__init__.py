"""Meshes and sphere maps as arrays: batched 3x3 algebra, exact orientation signs, face
predicates, charts, Laplacians, sparse solves, reference tetrahedra, validation, the
distortion measures and certificate, and the frame of a map.
"""
