"""hlm-toolkit's model layer: model files, the high-level model, errors.

Importing this package needs only numpy and PyYAML.
"""

from hlm.build import HighLevelModel, HLMState, build_hlm
from hlm.errors import HLMError, ModelFileError, ModelValidationError
from hlm.graph import Figures, to_networkx
from hlm.io import load_model, parse_model
from hlm.model import Condition, Model, RolloutCounts, State, Subsystem
from hlm.regions import Ball, Box, Region

__version__ = "0.1.0"


def load_hlm(path: str) -> HighLevelModel:
    """Load a model file and build its HLM (see :func:`load_model`, :func:`build_hlm`)."""
    return build_hlm(load_model(path))


__all__ = [
    "Ball",
    "Box",
    "Condition",
    "Figures",
    "HLMError",
    "HLMState",
    "HighLevelModel",
    "Model",
    "ModelFileError",
    "ModelValidationError",
    "Region",
    "RolloutCounts",
    "State",
    "Subsystem",
    "__version__",
    "build_hlm",
    "load_hlm",
    "load_model",
    "parse_model",
    "to_networkx",
]
