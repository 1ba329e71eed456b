"""Photometric augmentation of a (3, H, W) image in [0, 1]; geometry, and so every label, is unchanged.

After SPNv2's list (notes: brightness/contrast, blur, noise, each with probability ``p``); the
bbox-aware dropout and sun flare and the offline style augmentation are left out. Geometric
augmentation is deliberately absent: it would change the pose label.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torchvision.transforms.v2 import functional as TF

__all__ = ["PhotometricAugment"]


class PhotometricAugment:
    """Random brightness/contrast, Gaussian blur and Gaussian noise.

    Args:
        p: probability of each of the three operations.
        brightness: brightness offset drawn from U(-b, b) (fraction of full scale).
        contrast: contrast factor drawn from U(1 - c, 1 + c), around the image mean.
        blur_sigma: (min, max) Gaussian blur sigma in pixels.
        noise_std: (min, max) std of additive Gaussian noise (fraction of full scale).

    Shape:
        (3, H, W) float in [0, 1] -> same.
    """

    def __init__(
        self,
        *,
        p: float,
        brightness: float,
        contrast: float,
        blur_sigma: tuple[float, float],
        noise_std: tuple[float, float],
    ) -> None:
        self.p = p
        self.brightness = brightness
        self.contrast = contrast
        self.blur_sigma = tuple(blur_sigma)
        self.noise_std = tuple(noise_std)

    def _uniform(self, lo: float, hi: float) -> float:
        return lo + (hi - lo) * torch.rand(()).item()

    def __call__(self, image: Tensor) -> Tensor:
        if torch.rand(()) < self.p:
            mean = image.mean()
            factor = self._uniform(1 - self.contrast, 1 + self.contrast)
            image = (image - mean) * factor + mean + self._uniform(-self.brightness, self.brightness)
        if torch.rand(()) < self.p:
            sigma = self._uniform(*self.blur_sigma)
            k = 2 * int(round(2 * sigma)) + 1
            image = TF.gaussian_blur(image, [k, k], [sigma, sigma])
        if torch.rand(()) < self.p:
            image = image + torch.randn_like(image) * self._uniform(*self.noise_std)
        return image.clamp(0.0, 1.0)
