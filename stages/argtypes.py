"""Argument types shared by every subcommand's parser."""
from __future__ import annotations

import argparse


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1, with a message naming the bad value."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return v


def _two_ints(text: str, order: str, example: str, minimum: int) -> tuple[int, int]:
    """`AxB` -> (A, B), each at least `minimum`; ArgumentTypeError naming the text, the `order` and an example."""
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"image size {text!r} is not {order}, e.g. {example}") from None
    if a < minimum or b < minimum:
        raise argparse.ArgumentTypeError(f"image size {text!r} is too small (each side at least {minimum})")
    return a, b


def image_size_wh(text: str) -> tuple[int, int]:
    """argparse type: an image size `WxH` in pixels (each at least 16), e.g. 640x360."""
    return _two_ints(text, "WxH", "640x360", 16)


def image_size_hw(text: str) -> tuple[int, int]:
    """argparse type: a model input size `HxW` in pixels per camera (each at least 1), e.g. 126x224."""
    return _two_ints(text, "HxW", "126x224", 1)


def image_sizes_hw(text: str) -> tuple[str, ...]:
    """argparse type: comma-separated `HxW` sizes, e.g. 98x168,126x224 (each checked by image_size_hw)."""
    sizes = tuple(s.strip().lower() for s in text.split(",") if s.strip())
    if not sizes:
        raise argparse.ArgumentTypeError(f"{text!r}: expected sizes HxW, e.g. 98x168,126x224")
    for s in sizes:
        image_size_hw(s)
    return sizes


def engine_specs(text: str) -> tuple[str, ...]:
    """argparse type: distinct comma-separated engine specs ENGINE[:PRECISION] (runtime.engines.parse_engine), e.g.
    onnxruntime,openvino,openvino:bf16."""
    from runtime.engines import parse_engine

    vals = tuple(s.strip() for s in text.split(",") if s.strip())
    try:
        for v in vals:
            parse_engine(v)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    if not vals or len(set(vals)) != len(vals):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct engine specs, e.g. onnxruntime,openvino")
    return vals


def floats(text: str) -> tuple[float, ...]:
    """argparse type: comma-separated numbers, e.g. 0.25,0.5,1 (empty: none)."""
    try:
        return tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of numbers") from None


def ints(text: str) -> tuple[int, ...]:
    """argparse type: comma-separated positive integers, e.g. 1,16,64."""
    try:
        vals = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None
    if not vals or min(vals) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected positive integers")
    return vals


def fraction(text: str) -> float:
    """argparse type: a fraction in [0, 1), e.g. of the logs held out or of the steps warmed up."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1), got {text}")
    return v
