"""Frame checks and the one resize rule of all source-video loaders: center-crop to the aspect, then resize."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

from veorl_torchrl.data.video.options import ImageSize, normalize_image_size

__all__ = [
    "center_crop_box",
    "read_image",
    "read_image_and_size",
    "resize_frames",
    "resize_image",
    "uint8_fix",
    "validate_frames",
]

#: PIL's bilinear filter widens its support when shrinking, so it averages every source pixel (antialiased).
RESAMPLE = Image.Resampling.BILINEAR
#: Shrink by whole factors with a box filter first when the scale is this large or more (PIL's
#: ``reducing_gap``); saves time on very large frames and looks the same at 64x64.
REDUCING_GAP = 3.0


def center_crop_box(width: int, height: int, target: tuple[int, int]) -> tuple[float, float, float, float]:
    """The largest centered ``(left, top, right, bottom)`` box of a ``width`` x ``height`` image with the
    aspect ratio of ``target`` = ``(height, width)``."""
    target_height, target_width = target
    aspect = target_width / target_height
    if width / height > aspect:
        crop = height * aspect
        left = (width - crop) / 2
        return (left, 0.0, left + crop, float(height))
    crop = width / aspect
    top = (height - crop) / 2
    return (0.0, top, float(width), top + crop)


def resize_image(image: Image.Image, size: ImageSize) -> np.ndarray:
    """Center-crop ``image`` to the aspect ratio of ``size`` and resize it (antialiased) to ``size``.

    Args:
        image: Any PIL image; it is converted to RGB first.
        size: Output size, an int (square) or ``(height, width)``.

    Returns:
        ``uint8`` array of shape ``(height, width, 3)``.
    """
    height, width = normalize_image_size(size)
    if image.mode != "RGB":
        image = image.convert("RGB")
    if image.size != (width, height):
        # Crop first: resize(box=...) would let the filter read pixels outside the box at its edges.
        left, top, right, bottom = center_crop_box(image.width, image.height, (height, width))
        box = (round(left), round(top), round(right), round(bottom))
        if box != (0, 0, image.width, image.height):
            image = image.crop(box)
        image = image.resize((width, height), RESAMPLE, reducing_gap=REDUCING_GAP)
    return np.asarray(image, dtype=np.uint8)


def read_image(path: str | Path, size: ImageSize) -> np.ndarray:
    """Read an image file (JPEG, PNG, ...) as a center-cropped, resized ``uint8`` ``(height, width, 3)`` array.

    JPEGs are decoded at a reduced scale (libjpeg's DCT scaling, ``Image.draft``) whenever the crop still
    has at least twice the output size, which makes reading 1600x900 frames about 4x faster.

    Raises:
        OSError: If the file is missing, truncated or not an image (``PIL.UnidentifiedImageError``).
    """
    return read_image_and_size(path, size)[0]


def read_image_and_size(path: str | Path, size: ImageSize) -> tuple[np.ndarray, tuple[int, int]]:
    """:func:`read_image`, plus the file's own ``(width, height)`` before resizing.

    Raises:
        OSError: If the file is missing, truncated or not an image (``PIL.UnidentifiedImageError``).
    """
    height, width = normalize_image_size(size)
    with Image.open(path) as image:
        raw = (image.width, image.height)
        left, top, right, bottom = center_crop_box(image.width, image.height, (height, width))
        scale = 2 * max(height / (bottom - top), width / (right - left))
        if scale < 1:
            image.draft("RGB", (max(1, int(image.width * scale)), max(1, int(image.height * scale))))
        return resize_image(image, (height, width)), raw


def uint8_fix(array: np.ndarray) -> str:
    """What the values of a frame array that is not ``uint8`` say about converting it, with the fix.

    Floats in [0, 1] need scaling by 255; values already in [0, 255] only need a cast; anything else (negative,
    above 255, NaN or infinite) has no obvious conversion, so the range found is named instead.
    """
    kind = array.dtype.kind
    if kind not in "biuf":
        return "not numbers; fix: store the frames as a uint8 numpy array, e.g. np.asarray(frames, dtype=np.uint8)"
    if array.size == 0:
        return "no values; fix: store uint8 frames (0..255)"
    if kind == "b":
        return "values are booleans; fix: convert with x.astype(np.uint8) * 255"
    if kind == "f":
        bad = ~np.isfinite(array)
        if bad.any():
            finite = array[~bad]
            rest = f" (finite values in [{finite.min():g}, {finite.max():g}])" if finite.size else ""
            return (
                f"{int(np.isnan(array).sum()):,} NaN and {int(np.isinf(array).sum()):,} infinite values{rest}; "
                "fix: repair or drop those frames, then store uint8 (0..255)"
            )
    low, high = array.min(), array.max()
    found = f"values in [{low:g}, {high:g}]"
    if kind == "f" and low >= 0 and high <= 1:
        return f"{found}, i.e. floats in [0, 1]; fix: scale them to 0..255, (x * 255).round().astype(np.uint8)"
    if low >= 0 and high <= 255:
        cast = "x.round().astype(np.uint8)" if kind == "f" else "x.astype(np.uint8)"
        return f"{found}, already in 0..255; fix: cast them without scaling, {cast}"
    return (
        f"{found}, outside both [0, 1] and [0, 255]; fix: rescale the values to 0..255 as your data defines them "
        "(e.g. undo a normalisation), then store uint8"
    )


def validate_frames(frames: object, origin: str) -> np.ndarray:
    """Check that ``frames`` is a ``uint8`` ``(T, H, W, 3)`` array, accepting ``(T, 3, H, W)`` by transposing it.

    Args:
        frames: The candidate array.
        origin: File or source name, used in the error message.

    Returns:
        ``frames`` as a ``(T, H, W, 3)`` array (a transposed view for channel-first input).

    Raises:
        ValueError: If ``frames`` is not a uint8 array of one of the two shapes.
    """
    if not isinstance(frames, np.ndarray):
        raise ValueError(
            f"{origin}: frames must be a numpy array, got {type(frames).__name__}; fix: pass np.asarray(frames)"
        )
    if frames.dtype != np.uint8:
        raise ValueError(f"{origin}: frames must be uint8 (0..255), got dtype {frames.dtype}: {uint8_fix(frames)}")
    if frames.ndim == 4 and frames.shape[-1] == 3:
        return frames
    if frames.ndim == 4 and frames.shape[1] == 3:
        return frames.transpose(0, 2, 3, 1)
    raise ValueError(
        f"{origin}: frames must have shape (T, H, W, 3) (or channel-first (T, 3, H, W)), got {frames.shape}; "
        "fix: store RGB frames, e.g. np.repeat(gray[..., None], 3, axis=-1) for grayscale"
    )


def resize_frames(frames: np.ndarray, size: ImageSize, *, origin: str = "frames") -> np.ndarray:
    """Center-crop and resize every frame of a clip (see :func:`resize_image`).

    Args:
        frames: ``uint8`` array of shape ``(T, H, W, 3)`` (``(T, 3, H, W)`` is accepted too).
        size: Output size, an int (square) or ``(height, width)``.
        origin: Name of the source, used in error messages.

    Returns:
        ``uint8`` array of shape ``(T, height, width, 3)``; ``frames`` itself when it already has that size.
    """
    frames = validate_frames(frames, origin)
    height, width = normalize_image_size(size)
    if frames.shape[1:3] == (height, width):
        return frames
    out = np.empty((frames.shape[0], height, width, 3), dtype=np.uint8)
    for t, frame in enumerate(frames):
        out[t] = resize_image(Image.fromarray(np.ascontiguousarray(frame)), (height, width))
    return out
