"""Token cache with a fake deterministic encoder: values, float16, resume, checksum keying, bad outputs."""
import numpy as np
import pytest

from dataset.token_cache import TokenCache, build_token_cache, cache_dir, token_shape
from runtime.contract import CAMERA_ORDER

SHAPE = (64, 256)  # what FakeEncoder returns
from dataset.reader import load_dataset


class FakeEncoder:
    """(64, 256) tokens from the mean colour of each camera; counts its calls."""

    def __init__(self, scale=1.0):
        self.calls = 0
        self.scale = scale

    def __call__(self, images):
        self.calls += 1
        assert tuple(images) == CAMERA_ORDER
        means = np.array([images[c].mean() for c in CAMERA_ORDER])  # (4,)
        return self.scale * (np.repeat(means, 16)[:, None] / 255.0 + np.linspace(0, 1, 256)[None])


def test_cache_build_read_and_resume(reference_build, fake_root):
    enc = FakeEncoder()
    s = build_token_cache(reference_build, fake_root, "mini", enc, "fake-v1", token_shape=SHAPE, progress=False)
    tokens = load_dataset(reference_build)["tokens"]
    assert s["scenes_encoded"] == len(tokens) == enc.calls
    cache = TokenCache(reference_build, "fake-v1")
    assert sorted(cache.tokens) == sorted(tokens.tolist())
    from scenes.loader import SceneLoader

    loader = SceneLoader(fake_root, "mini")
    t = str(tokens[3])
    images = loader.get_scene(t, camera_names=CAMERA_ORDER).current_frame.cameras.images(CAMERA_ORDER)
    expect = FakeEncoder()(images)
    assert cache[t].dtype == np.float16 and cache[t].shape == (64, 256)
    np.testing.assert_allclose(cache[t].astype(np.float32), expect, atol=1e-3)
    assert cache.stack(tokens[:2].tolist()).shape == (2, 64, 256)
    # resume: nothing to do; a lost file is redone alone
    s = build_token_cache(reference_build, fake_root, "mini", enc, "fake-v1", token_shape=SHAPE, progress=False)
    assert s["scenes_encoded"] == 0
    files = sorted(cache_dir(reference_build, "fake-v1").glob("*.npz"))
    files[0].unlink()
    s = build_token_cache(reference_build, fake_root, "mini", enc, "fake-v1", token_shape=SHAPE, progress=False)
    assert s["logs_encoded"] == 1 and s["scenes_encoded"] == 2
    # another checksum is another cache
    build_token_cache(reference_build, fake_root, "mini", FakeEncoder(2.0), "fake-v2", token_shape=SHAPE,
                      progress=False)
    np.testing.assert_allclose(TokenCache(reference_build, "fake-v2")[t].astype(np.float32), 2 * expect, atol=4e-3)
    with pytest.raises(KeyError):
        cache["nope"]


def test_bad_encoder_output_is_named(reference_build, fake_root):
    with pytest.raises(ValueError, match="shape"):
        build_token_cache(reference_build, fake_root, "mini", lambda im: np.zeros((64, 255)), "bad-shape",
                          token_shape=SHAPE, progress=False)
    with pytest.raises(ValueError, match="non-finite"):
        build_token_cache(reference_build, fake_root, "mini", lambda im: np.full((64, 256), np.nan), "bad-nan",
                          token_shape=SHAPE, progress=False)
    with pytest.raises(ValueError, match="float16"):
        build_token_cache(reference_build, fake_root, "mini", lambda im: np.full((64, 256), 1e6), "bad-range",
                          token_shape=SHAPE, progress=False)
    with pytest.raises(ValueError, match="encoder_checksum"):
        build_token_cache(reference_build, fake_root, "mini", FakeEncoder(), "", token_shape=SHAPE, progress=False)


def test_worker_processes_write_the_same_tokens(reference_build, fake_root):
    """Logs encoded by two spawned workers (the encoder pickled to them) equal the one-process build."""
    from parallel import Parallel

    build_token_cache(reference_build, fake_root, "mini", FakeEncoder(), "fake-one", token_shape=SHAPE,
                      progress=False)
    s = build_token_cache(reference_build, fake_root, "mini", FakeEncoder(), "fake-two", token_shape=SHAPE, progress=False,
                          parallel=Parallel(workers=2))
    one, two = TokenCache(reference_build, "fake-one"), TokenCache(reference_build, "fake-two")
    assert s["logs_encoded"] == s["logs"] > 1 and sorted(one.tokens) == sorted(two.tokens)
    np.testing.assert_array_equal(one.stack(one.tokens), two.stack(one.tokens))


def test_token_shape_comes_from_the_encoder_config(reference_build, fake_root):
    """The tiny model's tokens are (64, 128), DrivoR's (64, 256); a cache refuses tokens of another shape."""
    from models.config import paper, tiny

    assert token_shape(tiny()) == (64, 128) and token_shape(paper()) == (64, 256)
    narrow = lambda im: FakeEncoder()(im)[:, :128]  # noqa: E731
    build_token_cache(reference_build, fake_root, "mini", narrow, "fake-tiny", token_shape=token_shape(tiny()),
                      progress=False)
    assert TokenCache(reference_build, "fake-tiny").shape == token_shape(tiny())
    with pytest.raises(ValueError, match="shape"):
        build_token_cache(reference_build, fake_root, "mini", FakeEncoder(), "fake-tiny", token_shape=SHAPE,
                          progress=False)
