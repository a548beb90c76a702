"""mdcsan: spiking actor networks for deep reinforcement learning (MDC-SAN, AAAI 2022)."""

__version__ = "0.1.0"

from . import evaluate as evaluate  # noqa: E402
from .actors import make_actor  # noqa: E402
from .config import TrainConfig  # noqa: E402
from .errors import UserError  # noqa: E402
from .neurons import NeuronKind, register_neuron  # noqa: E402
from .nir_export import export_nir, read_nir  # noqa: E402
from .runs import load_policy  # noqa: E402
from .train import TrainingStopped, train_run  # noqa: E402

__all__ = ["NeuronKind", "TrainConfig", "TrainingStopped", "UserError", "export_nir", "load_policy", "make_actor",
           "read_nir", "register_neuron", "train_run", "__version__"]
