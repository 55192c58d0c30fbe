"""Observation encoders and decoders: the DreamerV2 conv pair used by VeoRL, and MLPs for vector observations.

Reference: paper Appendix Table "hyperparameters" (image encoder depth 32, 64x64 images) and the DreamerV2
architecture the authors' code uses (4 convs, kernel 4, stride 2, ELU; decoder transposed kernels 5,5,6,6).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator, Sequence

import torch
from torch import Tensor, nn

from veorl_torchrl.modules.row_blocks import row_blocked

__all__ = [
    "ConvDecoder",
    "ConvEncoder",
    "MLP",
    "MLPDecoder",
    "MLPEncoder",
    "check_image_size",
    "decoder_image_sizes",
    "decoder_kernel_sizes",
    "decoder_output_size",
    "preprocess_pixels",
    "suggest_decoder_kernels",
]


PIXEL_RANGES = ("centered", "unit")


def preprocess_pixels(pixels: Tensor, dtype: torch.dtype | None = None, *, float_range: str = "centered") -> Tensor:
    """Map images to the model's input range ``[-0.5, 0.5]``, as ``dtype`` (None: float32 for uint8 images, the
    images' own dtype for floating ones).

    uint8 images are scaled as ``x / 255 - 0.5`` (in float32, or in float64 for ``dtype=torch.float64``, then cast
    to ``dtype``). Floating images are read by ``float_range``: ``"centered"`` takes them to be in ``[-0.5, 0.5]``
    already and only casts them; ``"unit"`` takes them in ``[0, 1]`` (TorchRL's ``ToTensorImage``) and shifts them
    by ``-0.5``. Values outside the expected range raise (a wrong range would silently shift every image).
    """
    if float_range not in PIXEL_RANGES:
        raise ValueError(f"preprocess_pixels: float_range={float_range!r}; expected one of {list(PIXEL_RANGES)}.")
    if pixels.dtype == torch.uint8:
        scaled = pixels.to(torch.float64 if dtype == torch.float64 else torch.float32).div_(255.0).sub_(0.5)
        return scaled if dtype is None else scaled.to(dtype)
    if not pixels.is_floating_point():
        raise TypeError(f"pixels must be uint8 or floating point, got dtype {pixels.dtype}.")
    low, high = (-0.5, 0.5) if float_range == "centered" else (0.0, 1.0)
    if pixels.numel() and (pixels.amin() < low - 1e-3 or pixels.amax() > high + 1e-3):
        other = "unit" if float_range == "centered" else "centered"
        raise ValueError(
            f"float pixels must be in [{low:g}, {high:g}] with pixel_range={float_range!r} (got values in "
            f"[{float(pixels.amin()):.3g}, {float(pixels.amax()):.3g}]); pass uint8 images in [0, 255], or build "
            f"the world model with pixel_range={other!r} (model.pixel_range) if that is your images' range."
        )
    if float_range == "unit":
        pixels = pixels - 0.5
    return pixels if dtype is None else pixels.to(dtype)


def _conv_out(size: int, kernel: int, stride: int) -> int:
    return (size - kernel) // stride + 1


class ConvEncoder(nn.Module):
    """Conv image encoder: ``num_layers`` convs of kernel 4 and stride 2, widths ``depth * 2**i``, ELU, flatten.

    Args:
        image_size: input height and width (int for square images, or ``(H, W)``).
        in_channels: image channels (3 for RGB).
        depth: width of the first conv (32 in the paper; 96 for MineDojo).
        num_layers: number of convs; None gives 4 (the paper's) or, for images too small for 4, as many as
            fit (3 for 32x32).
        kernel_size: conv kernel (4).
        stride: conv stride (2).
        channels_last: run the convs in channels-last memory format (faster on CPU and GPU).
        pixel_range: the range of floating inputs, ``"centered"`` (``[-0.5, 0.5]``) or ``"unit"`` (``[0, 1]``,
            TorchRL's ``ToTensorImage``); see :func:`preprocess_pixels`. uint8 inputs are ``[0, 255]`` either way.

    Inputs are ``[*, C, H, W]`` images, uint8 (scaled by :func:`preprocess_pixels`) or float in
    ``[-0.5, 0.5]``, both cast to the convs' parameter dtype (so the encoder works after ``.to(torch.float64)`` or
    ``.to(torch.bfloat16)``; under autocast the parameters stay float32 and so do the inputs); the output is
    ``[*, out_features]`` (1024 for 64x64 with depth 32).

    Examples:
        >>> enc = ConvEncoder(image_size=64)
        >>> enc(torch.zeros(2, 5, 3, 64, 64, dtype=torch.uint8)).shape
        torch.Size([2, 5, 1024])
    """

    def __init__(
        self,
        *,
        image_size: int | Sequence[int] = 64,
        in_channels: int = 3,
        depth: int = 32,
        num_layers: int | None = None,
        kernel_size: int = 4,
        stride: int = 2,
        channels_last: bool = True,
        pixel_range: str = "centered",
    ) -> None:
        super().__init__()
        if pixel_range not in PIXEL_RANGES:
            raise ValueError(f"ConvEncoder: pixel_range={pixel_range!r}; expected one of {list(PIXEL_RANGES)}.")
        self.pixel_range = pixel_range
        height, width = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        if num_layers is None:
            num_layers = _max_layers(min(height, width), kernel_size, stride, limit=4)
        self.image_shape = (in_channels, height, width)
        layers: list[nn.Module] = []
        channels, h, w = in_channels, height, width
        for i in range(num_layers):
            out = depth * 2**i
            h, w = _conv_out(h, kernel_size, stride), _conv_out(w, kernel_size, stride)
            if h < 1 or w < 1:
                raise ValueError(
                    f"ConvEncoder: image_size {(height, width)} is too small for {num_layers} convs of kernel "
                    f"{kernel_size} and stride {stride} (layer {i + 1} would have no pixels); use fewer "
                    "layers (num_layers) or larger images."
                )
            layers += [nn.Conv2d(channels, out, kernel_size, stride), nn.ELU(inplace=True)]
            channels = out
        self.net = nn.Sequential(*layers)
        self.out_features = channels * h * w
        self.channels_last = channels_last

    def forward(self, pixels: Tensor) -> Tensor:
        if pixels.dim() < 3 or tuple(pixels.shape[-3:]) != self.image_shape:
            raise ValueError(
                f"ConvEncoder: expected images of shape [*, {', '.join(map(str, self.image_shape))}] "
                f"(channels first), got {tuple(pixels.shape)}. Resize the data or build the encoder with "
                "the matching image_size / in_channels."
            )
        lead = pixels.shape[:-3]
        x = preprocess_pixels(pixels, self.net[0].weight.dtype, float_range=self.pixel_range)
        x = x.reshape(-1, *self.image_shape)
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        return self.net(x).reshape(*lead, self.out_features)


def _max_layers(size: int, kernel: int, stride: int, *, limit: int) -> int:
    layers = 0
    while layers < limit and _conv_out(size, kernel, stride) >= 1:
        size = _conv_out(size, kernel, stride)
        layers += 1
    return max(layers, 1)


def decoder_kernel_sizes(image_size: int) -> tuple[int, ...]:
    """Transposed-conv kernels (stride 2, from a 1x1 map) that produce ``image_size`` pixels.

    64 gives DreamerV2's ``(5, 5, 6, 6)``; other sizes take the fewest layers of kernels 5 and 6,
    in non-decreasing order.
    """
    for kernels in _default_kernel_stacks():
        if decoder_output_size(kernels) == image_size:
            return kernels
    raise ValueError(
        f"decoder_kernel_sizes: no stack of stride-2 transposed convs with kernels 5/6 gives {image_size} "
        "pixels; pass kernel_sizes explicitly or use an image size such as 32, 64 or 128."
    )


def _default_kernel_stacks() -> Iterator[tuple[int, ...]]:
    """The kernel stacks :func:`decoder_kernel_sizes` chooses from: 1 to 7 kernels of 5 and 6, non-decreasing,
    fewest layers first."""
    for num in range(1, 8):
        yield from itertools.combinations_with_replacement((5, 6), num)


def decoder_output_size(kernel_sizes: Sequence[int], stride: int = 2) -> int:
    """The image side a stack of transposed convs of ``kernel_sizes`` and ``stride`` makes from a 1x1 map: each
    layer takes ``s`` pixels to ``(s - 1) * stride + k``.

    Examples:
        >>> decoder_output_size((5, 5, 6, 6))
        64
    """
    size = 1
    for k in kernel_sizes:
        size = (size - 1) * stride + k
    return size


def decoder_image_sizes(
    kernel_sizes: Sequence[int] | None = None, *, min_size: int = 16, max_size: int = 256
) -> list[int]:
    """The image sizes (``min_size`` to ``max_size``) a :class:`ConvDecoder` can be built for: with
    ``kernel_sizes=None`` (the default kernels, :func:`decoder_kernel_sizes`) every size a stack of 5s and 6s
    reaches, else the one size of ``kernel_sizes``."""
    if kernel_sizes is not None:
        return [decoder_output_size(kernel_sizes)]
    sizes = map(decoder_output_size, _default_kernel_stacks())
    return sorted({s for s in sizes if min_size <= s <= max_size})


def suggest_decoder_kernels(image_size: int) -> tuple[int, ...] | None:
    """Non-decreasing stride-2 transposed-conv kernels (3 to 9) that make ``image_size`` pixels, as close to the
    default 5s and 6s as possible, or None when there are none. The search keeps within one layer of the default
    kernels' layer count for the nearest size they make (4 near 64, 3 near 32), so the widths stay alike."""
    nearest = min(decoder_image_sizes(min_size=1), key=lambda s: (abs(s - image_size), s))
    layers = len(decoder_kernel_sizes(nearest))
    fits = [
        kernels
        for num in range(max(layers - 1, 1), layers + 2)
        for kernels in itertools.combinations_with_replacement(range(3, 10), num)
        if decoder_output_size(kernels) == image_size
    ]
    if not fits:
        return None
    return min(fits, key=lambda kernels: (max(abs(k - 5.5) for k in kernels), abs(len(kernels) - layers), kernels))


def check_image_size(image_size: int, kernel_sizes: Sequence[int] | None = None) -> tuple[int, ...]:
    """The decoder kernels for ``image_size`` pixels: ``kernel_sizes`` if they make that size, else (None) the
    default ones (:func:`decoder_kernel_sizes`).

    Raises:
        ValueError: the kernels make another size (or, for None, no default stack makes ``image_size``); the
            message lists the sizes they can make and kernels that make ``image_size``, if any.
    """
    if kernel_sizes is not None and decoder_output_size(kernel_sizes) == image_size:
        return tuple(kernel_sizes)
    if kernel_sizes is None and image_size in decoder_image_sizes(min_size=1, max_size=image_size):
        return decoder_kernel_sizes(image_size)
    made = ", ".join(map(str, decoder_image_sizes(kernel_sizes)))
    what = f"kernel_sizes {list(kernel_sizes)} make" if kernel_sizes is not None else "the default kernels make"
    suggestion = suggest_decoder_kernels(image_size)
    fix = f"; kernel_sizes={list(suggestion)} make {image_size}" if suggestion else ""
    raise ValueError(f"a ConvDecoder cannot make {image_size}x{image_size} images: {what} {made} pixels{fix}.")


class ConvDecoder(nn.Module):
    """Transposed-conv image decoder: features -> mean image of a unit-variance Gaussian.

    ``Linear(features -> 32 * depth)``, then a stack of stride-2 transposed convs (DreamerV2: kernels 5,5,6,6,
    widths ``4d, 2d, d, C``, ELU between). The first transposed conv acts on a 1x1 map, so it is computed as
    the equivalent Linear layer (``32d -> 4d * k * k`` with one bias per channel), which is several times
    faster than a transposed conv on a 1x1 input and gives identical outputs.

    Args:
        in_features: size of the model state features.
        image_size: output height and width (square).
        out_channels: image channels.
        depth: decoder width (32).
        kernel_sizes: transposed-conv kernels; by default those of an enclosing :func:`use_decoder_kernels` block,
            else :func:`decoder_kernel_sizes` of ``image_size``.
        channels_last: run the convs in channels-last memory format.
        pixel_range: the range of floating *target* frames (``"centered"`` or ``"unit"``, as the encoder's), which
            :func:`~veorl_torchrl.objectives.sequence_terms.image_nll` maps to the model range before scoring.

    Inputs ``[*, in_features]``; outputs ``[*, C, H, W]`` means in the ``[-0.5, 0.5]`` pixel range.
    """

    def __init__(
        self,
        in_features: int,
        *,
        image_size: int = 64,
        out_channels: int = 3,
        depth: int = 32,
        kernel_sizes: Sequence[int] | None = None,
        channels_last: bool = True,
        pixel_range: str = "centered",
    ) -> None:
        super().__init__()
        if pixel_range not in PIXEL_RANGES:
            raise ValueError(f"ConvDecoder: pixel_range={pixel_range!r}; expected one of {list(PIXEL_RANGES)}.")
        self.pixel_range = pixel_range  # the range of the floating target frames its likelihood is scored on
        kernels = tuple(kernel_sizes) if kernel_sizes is not None else decoder_kernel_sizes(image_size)
        size = decoder_output_size(kernels)
        if size != image_size:
            raise ValueError(f"ConvDecoder: kernel_sizes {kernels} give {size} pixels, not image_size {image_size}.")
        n = len(kernels)
        widths = [depth * 2 ** (n - 2 - i) for i in range(n - 1)] + [out_channels]
        self.image_shape = (out_channels, image_size, image_size)
        self.linear = nn.Linear(in_features, 32 * depth)
        first_k = kernels[0]
        self._first_shape = (widths[0], first_k, first_k)
        # equivalent to ConvTranspose2d(32d, widths[0], first_k, 2) applied to a 1x1 map
        self.first = nn.Linear(32 * depth, widths[0] * first_k * first_k, bias=False)
        self.first_bias = nn.Parameter(torch.zeros(widths[0]))
        bound = 1.0 / math.sqrt(widths[0] * first_k * first_k)  # ConvTranspose2d's default fan-in
        nn.init.uniform_(self.first.weight, -bound, bound)
        nn.init.uniform_(self.first_bias, -bound, bound)
        layers: list[nn.Module] = []
        for i, k in enumerate(kernels[1:]):
            layers.append(nn.ELU(inplace=True))
            layers.append(nn.ConvTranspose2d(widths[i], widths[i + 1], k, 2))
        self.net = nn.Sequential(*layers)
        self.channels_last = channels_last

    def forward(self, features: Tensor) -> Tensor:
        lead = features.shape[:-1]
        x = self.first(self.linear(features.reshape(-1, features.shape[-1])))
        x = x.view(-1, *self._first_shape) + self.first_bias[:, None, None]
        if self.channels_last:
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.net(x)
        return x.reshape(*lead, *self.image_shape)


class MLP(nn.Module):
    """``num_layers`` hidden Linear+activation layers, then a Linear output (``num_layers=0``: one Linear).

    ELU and ReLU (exactly these ``activation`` classes) are built with ``inplace=True``: they overwrite the Linear
    output, which nothing else reads, and their backward then works from their own output (for ELU that skips
    recomputing ``exp``: ELU forward + backward about 15% faster on CPU, ``benchmarks/behavior_kernels.py``).
    Many rows on CPU run in blocks (:func:`~veorl_torchrl.modules.row_blocks.row_blocked`): same values, less
    time.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        *,
        hidden: int = 400,
        num_layers: int = 2,
        activation: type[nn.Module] = nn.ELU,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        size = in_features
        for _ in range(num_layers):
            layers += [nn.Linear(size, hidden), _inplace(activation)]
            size = hidden
        layers.append(nn.Linear(size, out_features))
        self.net = nn.Sequential(*layers)
        self.in_features, self.out_features = in_features, out_features

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] != self.in_features:
            raise ValueError(f"MLP: expected inputs of size {self.in_features} in the last dim, got {tuple(x.shape)}.")
        # On flat rows: a Linear returns a view for a [*, T, F] input, and an in-place activation on a view clones
        # the whole output again in the backward pass.
        out = row_blocked(self.net, x.reshape(-1, x.shape[-1]))
        return out.view(*x.shape[:-1], out.shape[-1])


# Activations whose in-place form saves only its output for the backward pass (with their default parameters).
_INPLACE_ACTIVATIONS = (nn.ELU, nn.ReLU)


def _inplace(activation: type[nn.Module]) -> nn.Module:
    """``activation(inplace=True)`` for ELU and ReLU, else ``activation()``."""
    if activation in _INPLACE_ACTIVATIONS:
        return activation(inplace=True)
    return activation()


class MLPEncoder(MLP):
    """Encoder for vector observations ``[*, obs_dim] -> [*, out_features]`` (ELU MLP)."""

    def __init__(self, obs_dim: int, *, out_features: int = 400, hidden: int = 400, num_layers: int = 2) -> None:
        super().__init__(obs_dim, out_features, hidden=hidden, num_layers=num_layers)


class MLPDecoder(MLP):
    """Decoder for vector observations ``[*, in_features] -> [*, obs_dim]`` (mean of a unit Gaussian)."""

    def __init__(self, in_features: int, obs_dim: int, *, hidden: int = 400, num_layers: int = 2) -> None:
        super().__init__(in_features, obs_dim, hidden=hidden, num_layers=num_layers)
