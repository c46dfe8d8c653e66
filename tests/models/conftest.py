import pytest


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory):
    """A 2-log synthetic split ("mini", 64x36 images, short logs): the real data path in a few seconds."""
    from scenes.world.generate import WorldConfig, generate_split
    from scoring.pdm_closed import add_pdm_closed_reference

    root = tmp_path_factory.mktemp("tiny_world")
    generate_split(root, "mini", num_logs=4, seed=0, image_size=(64, 36), progress=False,  # 6 scenes
                   config=WorldConfig.tiny(), finalize_cache=add_pdm_closed_reference)
    return root
