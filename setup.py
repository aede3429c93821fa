"""Packaging for meshlab-arap-sphere (``pip install .``; extras: test, dask, plots)."""
import pathlib
import re

from setuptools import find_packages, setup

HERE = pathlib.Path(__file__).resolve().parent


def read_version():
    text = (HERE / "meshlab_arap_sphere" / "__init__.py").read_text(encoding="utf-8")
    match = re.search(r'^__version__\s*=\s*["\']([^"\']+)["\']', text, re.MULTILINE)
    if match is None:
        raise RuntimeError("__version__ not found in meshlab_arap_sphere/__init__.py")
    return match.group(1)


setup(
    name="meshlab-arap-sphere",
    version=read_version(),
    description="As-rigid-as-possible spherical parametrization of closed genus-0 triangle "
                "meshes, with certified bijective output (pymeshlab filter and batch CLI)",
    long_description=(HERE / "README.md").read_text(encoding="utf-8"),
    long_description_content_type="text/markdown",
    license="GPL-3.0-or-later",
    license_files=["LICENSE"],
    python_requires=">=3.11",
    # the MeshLab filter-script presets (meshlab_arap_sphere.presets): the top-level filters/
    # folder, the one copy in the repository, installed as meshlab_arap_sphere/filters
    packages=find_packages(include=["meshlab_arap_sphere", "meshlab_arap_sphere.*"])
    + ["meshlab_arap_sphere.filters"],
    package_dir={"meshlab_arap_sphere.filters": "filters"},
    package_data={"meshlab_arap_sphere.filters": ["*.mlx"]},
    install_requires=[
        "pymeshlab>=2023.12",
        "numpy>=1.24",
        "scipy>=1.10",
        "fast-simplification>=0.1.7",
        "cholespy>=2.0",
        "cvxopt>=1.3",         # CHOLMOD's supernodal factorization for meshes of 50k vertices and more
        "numba>=0.59",         # compiled per-triangle kernels (numpy fallback without it)
        "tqdm>=4.60",          # batch progress bar
    ],
    extras_require={
        # the test extra pulls in the optional features too, so CI exercises them
        "test": ["pytest>=7", "matplotlib", "dask[distributed]"],
        "dask": ["dask[distributed]"],
        "plots": ["matplotlib"],
    },
    entry_points={"console_scripts": ["arap-sphere = meshlab_arap_sphere.cli:console_main"]},
    classifiers=[
        "Programming Language :: Python :: 3",
        "Operating System :: OS Independent",
        "Topic :: Scientific/Engineering",
    ],
)
