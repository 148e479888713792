"""The package list, which pyproject.toml cannot compute: every package under evsteer/, and the top-level conf/ and
experiments/ folders as evsteer.conf and evsteer.experiments (their folders and data files are in pyproject.toml)."""

from setuptools import find_packages, setup

setup(packages=[*find_packages(include=["evsteer*"]), "evsteer.conf", "evsteer.experiments"])
