"""Network architectures as plain ``torch.nn.Module`` s (no Lightning, no config reading)."""

from .fiberender import FiberEnder
from .hourglass import StackedHourglass
from .mlp import PointMLP
from .oripredictor import OriPredictor
from .unet import UNet

__all__ = ["FiberEnder", "OriPredictor", "PointMLP", "StackedHourglass", "UNet"]
