"""mdcsan: spiking actor networks for deep reinforcement learning (MDC-SAN, AAAI 2022)."""

__version__ = "0.1.0"

from . import evaluate as evaluate  # noqa: E402
from .nir_export import export_nir  # noqa: E402
from .runs import load_policy  # noqa: E402

__all__ = ["export_nir", "load_policy", "__version__"]
