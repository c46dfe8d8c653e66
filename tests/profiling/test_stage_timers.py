"""profiling.stage_timers: the new-scene heads stage never disturbs the scene K/V the other stages reuse."""
from __future__ import annotations

import warnings

import pytest

from export.onnx_export import export_model, random_weights_model
from profiling.stage_timers import NEW_SCENE_HEADS, VerifierStages


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    root, model = tmp_path_factory.mktemp("stage_timers"), random_weights_model("tiny", 3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random weights: UntrainedModelWarning
        for name, kv in (("plain", False), ("shared", True)):
            export_model(model, root / name, "tiny", trained=False, shared_kv=kv, log=lambda s: None)
    return root / "plain", root / "shared"


def _stages(onnx_dir) -> VerifierStages:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # random weights: UntrainedModelWarning
        return VerifierStages(onnx_dir, "fp32", 1)


def test_new_scene_heads_leave_the_reused_scene_kv_alone(dirs):
    st = _stages(dirs[1])
    heads, new_scene = st.make("heads"), st.make(NEW_SCENE_HEADS)
    heads()
    kept = st.verifier._kv_last  # (scene key, K/V) of the scene `heads` reuses
    new_scene()
    other = st._new_scene_verifier._kv_last
    new_scene()
    assert st._new_scene_verifier._kv_last[0] != other[0]  # every new-scene call makes new K/V ...
    heads()
    assert st.verifier._kv_last is kept  # ... and `heads` still reuses its scene's: no K/V graph run


def test_plain_dirs_time_new_scenes_on_the_one_verifier(dirs):
    st = _stages(dirs[0])
    st.make(NEW_SCENE_HEADS)()
    assert st._new_scene_verifier is None  # no per-scene state to protect: no second Verifier loaded
