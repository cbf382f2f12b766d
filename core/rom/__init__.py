"""granrom.core.rom: the reduced-order model (features, training, model files, predictor, reduced DEM).

The runtime names (model file and predictor) import without scikit-learn; the training names
(``train_model``, ``OccupancyControlFeatures``, ...) load sklearn on first use.
"""
from granrom.core.rom.modelfile import ModelFileError, RomModel, load_model, read_model_attrs, save_model
from granrom.core.rom.predictor import Prediction, Predictor

_LAZY = {
    "OccupancyControlFeatures": "granrom.core.rom.features",
    "train_model": "granrom.core.rom.train",
    "train_synthetic_model": "granrom.core.rom.train",
    "make_synthetic_samples": "granrom.core.rom.train",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'granrom.core.rom' has no attribute {name!r}")


__all__ = ["ModelFileError", "RomModel", "load_model", "read_model_attrs", "save_model", "Prediction",
           "Predictor", *_LAZY]
