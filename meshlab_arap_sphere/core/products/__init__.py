"""What is made from a certified map: remeshing through the sphere, texture coordinates,
spherical-harmonic descriptors.
"""
