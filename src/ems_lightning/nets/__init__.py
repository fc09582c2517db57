"""Network architectures as plain ``torch.nn.Module`` s (no Lightning, no config reading)."""

from .unet import UNet

__all__ = ["UNet"]
