"""The CLI's argparse types for sizes: the order they read, the bounds they enforce, the errors they give."""
import argparse

import pytest

from stages.argtypes import image_size_hw, image_size_wh, image_sizes_hw


def test_sizes_read_in_their_stated_order():
    assert image_size_wh("640x360") == (640, 360)
    assert image_size_wh("640X360") == (640, 360)
    assert image_size_hw("126x224") == (126, 224)
    assert image_sizes_hw(" 98x168, 126x224 ,") == ("98x168", "126x224")


@pytest.mark.parametrize("parse, text, message", [
    (image_size_wh, "640", "is not WxH, e.g. 640x360"),
    (image_size_wh, "640x360x3", "is not WxH"),
    (image_size_wh, "15x360", "too small \\(each side at least 16\\)"),
    (image_size_hw, "axb", "is not HxW, e.g. 126x224"),
    (image_size_hw, "0x224", "too small \\(each side at least 1\\)"),
    (image_sizes_hw, "126x224,0x5", "'0x5' is too small"),
    (image_sizes_hw, " , ", "expected sizes HxW"),
])
def test_bad_sizes_name_the_text_and_what_was_expected(parse, text, message):
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        parse(text)
