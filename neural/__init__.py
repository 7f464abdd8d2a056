"""DeepReach in PyTorch: a neural solver of the HJI variational inequality.

Public API:

* :class:`TrainingConfig`, :data:`PROFILES`, :func:`resolve_profile` - settings;
* :func:`train` (-> :class:`TrainResult`) - train a :class:`ValueModel` with
  checkpoints, resume and a NaN guard;
* :class:`NeuralValue` - batched V, grad V, the safety controller and V on a grid;
* :func:`load_native` and :func:`load_deepreach` (with a model card,
  :mod:`neural.io.card`) - models trained here or by DeepReach.

Importing this package imports torch; :mod:`reachbench` imports it only when a
run asks for the neural solver.
"""

from .training.config import TrainingConfig
from .io.card import load_deepreach
from .io.deepreach.weights import to_deepreach_state_dict
from .network.forms import ModelSpec, ValueModel, value_and_derivatives
from .inference import NeuralValue
from .io.native import load_native
from .training.losses import hji_residual
from .training.profiles import PROFILES
from .training.profiles import resolve as resolve_profile
from .training.trainer import TrainResult, build_model, train

__all__ = ["PROFILES", "ModelSpec", "NeuralValue", "TrainResult",
           "TrainingConfig", "ValueModel", "build_model", "hji_residual", "load_deepreach",
           "load_native", "resolve_profile", "to_deepreach_state_dict", "train",
           "value_and_derivatives"]
