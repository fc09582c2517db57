"""Network architectures as plain ``torch.nn.Module`` s (no Lightning, no config reading)."""

from .hourglass import StackedHourglass
from .mlp import PointMLP
from .unet import UNet

__all__ = ["PointMLP", "StackedHourglass", "UNet"]
