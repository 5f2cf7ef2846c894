"""setuptools' package list; everything else about the build is in pyproject.toml.

The scenario and training files stay in the repository's top-level ``configs/`` and ship
inside the package as ``stlcbf_gym.configs`` (one copy of each YAML; the package finds
them with ``importlib.resources``, checkout or not). ``[tool.setuptools.packages.find]``
cannot map a folder outside the package tree, so the list is built here.
"""
from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["stlcbf_gym", "stlcbf_gym.*"]), "stlcbf_gym.configs"],
    package_dir={"stlcbf_gym.configs": "configs"},
    package_data={"stlcbf_gym.configs": ["*.yaml"]},
)
