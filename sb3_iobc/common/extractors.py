"""Features extractor for ``Dict(image, vector, masks)`` observations: a small CNN and an MLP, masks left out.

The spatial encoder is sized for CPU training on 16x16 to 64x64 maps (SB3's NatureCNN needs 36x36 and spends
most of its compute on its first 8x8 convolution); adaptive pooling makes its output size independent of the map.
"""

from __future__ import annotations

import gymnasium as gym
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

DEFAULT_MASK_KEYS = ("token_mask", "action_mask")


class SpatialEncoder(nn.Module):
    """Three strided convolutions, then 4x4 adaptive average pooling and a linear layer.

    :param in_channels: image planes
    :param channels: output channels of the three convolutions
    :param out_dim: output features
    """

    def __init__(self, in_channels: int, channels: tuple[int, int, int] = (16, 32, 32), out_dim: int = 128) -> None:
        super().__init__()
        c1, c2, c3 = channels
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, c1, kernel_size=5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv2d(c1, c2, kernel_size=3, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(c2, c3, kernel_size=3, stride=2, padding=1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(4),
            nn.Flatten(),
            nn.Linear(c3 * 16, out_dim),
            nn.ReLU(),
        )

    def forward(self, x: th.Tensor) -> th.Tensor:
        # channels-last: oneDNN (and cuDNN) run these small convolutions faster in NHWC, backward included.
        x = x.contiguous(memory_format=th.channels_last)
        for layer in self.net:
            # On a 32x32 map the strided convolutions end at 4x4 already, where pooling to 4x4 is the identity; the
            # generic adaptive-pooling kernel still cost as much as a convolution, forward and backward.
            if isinstance(layer, nn.AdaptiveAvgPool2d) and x.shape[-2:] == (4, 4):
                continue
            x = layer(x)
        return x


class TokenObsExtractor(BaseFeaturesExtractor):
    """Encodes every image key with a :class:`SpatialEncoder` and every other Box key with an MLP; masks are skipped.

    Masks (``mask_keys``) are read by the action head directly from the observation, not through the features.

    :param observation_space: a ``Dict`` observation space
    :param cnn_channels: channels of the spatial encoder's convolutions
    :param cnn_output_dim: features per image key
    :param vector_hidden_dim: features per vector key
    :param mask_keys: keys that are masks, not features
    """

    def __init__(
        self,
        observation_space: gym.spaces.Dict,
        cnn_channels: tuple[int, int, int] | list[int] = (16, 32, 32),
        cnn_output_dim: int = 128,
        vector_hidden_dim: int = 64,
        mask_keys: tuple[str, ...] | list[str] = DEFAULT_MASK_KEYS,
    ) -> None:
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(f"TokenObsExtractor needs a Dict observation space, got {observation_space}")
        encoders: dict[str, nn.Module] = {}
        total = 0
        for key, space in observation_space.spaces.items():
            if key in mask_keys:
                continue
            if not isinstance(space, spaces.Box):
                raise TypeError(f"observation key {key!r}: only Box spaces are supported, got {space}")
            if is_image_space(space, check_channels=False) and len(space.shape) == 3:
                encoders[key] = SpatialEncoder(space.shape[0], tuple(cnn_channels), cnn_output_dim)  # type: ignore[arg-type]
                total += cnn_output_dim
            else:
                n = int(th.tensor(space.shape).prod())
                encoders[key] = nn.Sequential(nn.Flatten(), nn.Linear(n, vector_hidden_dim), nn.ReLU())
                total += vector_hidden_dim
        if not encoders:
            raise ValueError("TokenObsExtractor: the observation has no key to encode besides masks")
        super().__init__(observation_space, features_dim=total)
        self.extractors = nn.ModuleDict(encoders)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return th.cat([enc(observations[key]) for key, enc in self.extractors.items()], dim=1)
