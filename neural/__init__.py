"""DeepReach in PyTorch: a neural solver of the HJI variational inequality.

Public API:

* :class:`TrainingConfig`, :data:`PROFILES`, :func:`resolve_profile` - settings;
* :func:`train` (-> :class:`TrainResult`) - train a :class:`ValueModel` with
  checkpoints, resume and a NaN guard;
* :class:`NeuralValue` - batched V, grad V, the safety controller and V on a grid;
* :func:`load_native` and :func:`load_deepreach` (with
  :class:`DeepReachNormalisation`) - models trained here or by DeepReach.

Importing this package imports torch; :mod:`reachbench` imports it only when a
run asks for the neural solver.
"""

from .config import TrainingConfig
from .deepreach_checkpoint import DeepReachNormalisation, load_deepreach, to_deepreach_state_dict
from .forms import ModelSpec, ValueModel, value_and_derivatives
from .inference import NeuralValue
from .loading import load_native
from .losses import hji_residual
from .profiles import PROFILES
from .profiles import resolve as resolve_profile
from .trainer import TrainResult, build_model, train

__all__ = ["PROFILES", "DeepReachNormalisation", "ModelSpec", "NeuralValue", "TrainResult",
           "TrainingConfig", "ValueModel", "build_model", "hji_residual", "load_deepreach",
           "load_native", "resolve_profile", "to_deepreach_state_dict", "train",
           "value_and_derivatives"]
