"""granrom.models: the shipped model files and their settled initial states (package data).

Find them with :func:`granrom.server.shipped.models_dir` (``GRANROM_MODELS_DIR`` overrides the
packaged folder); the files are described in README.md next to this file.
"""
