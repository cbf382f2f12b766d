"""Package discovery only (metadata lives in pyproject.toml).

The folders core/, server/ and clients/ are installed as granrom.core, granrom.server and
granrom.clients; setuptools' find cannot add the prefix, so it is added here. models/ (the shipped
model files, package data only) is installed as granrom.models.
"""
from setuptools import find_packages, setup

PACKAGES = [
    "granrom." + name
    for top in ("core", "server", "clients")
    for name in find_packages(include=[top, top + ".*"])
] + ["granrom.models"]

setup(packages=PACKAGES)
