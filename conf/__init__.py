"""This folder ships as the package ``evsteer.conf`` (pyproject.toml's package-dir), Hydra's ``pkg://evsteer.conf``
config source, which needs this file to find it."""
