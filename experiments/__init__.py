"""This folder ships as the package ``evsteer.experiments`` (pyproject.toml's package-dir), which conf/train.yaml's
``hydra.searchpath`` names (``pkg://evsteer.experiments``); Hydra needs this file to find it."""
