"""runtime/session.py: the one place ONNX Runtime sessions get their options."""
from __future__ import annotations

import onnxruntime as ort
import pytest

from runtime.session import OPTIMIZATION_LEVELS, inference_session, session_options

SPIN = "session.intra_op.allow_spinning"


def test_defaults_are_the_verifiers():
    so = session_options()
    assert so.get_session_config_entry(SPIN) == "0"
    assert so.graph_optimization_level == ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    assert so.execution_mode == ort.ExecutionMode.ORT_SEQUENTIAL and so.inter_op_num_threads == 1
    assert so.intra_op_num_threads == ort.SessionOptions().intra_op_num_threads  # onnxruntime's default
    assert so.enable_cpu_mem_arena and so.enable_mem_pattern


def test_every_option_reaches_the_session(tiny_dir, tmp_path):
    so = session_options(2, spinning=True, memory_arena=False, optimization="basic",
                         optimized_model_path=tmp_path / "opt.onnx", quiet=True)
    sess = inference_session(tiny_dir / "confidence.onnx", so)
    got = sess.get_session_options()
    assert got.intra_op_num_threads == 2 and got.get_session_config_entry(SPIN) == "1"
    assert not got.enable_cpu_mem_arena and not got.enable_mem_pattern
    assert got.graph_optimization_level == OPTIMIZATION_LEVELS["basic"] and got.log_severity_level == 3
    assert (tmp_path / "opt.onnx").stat().st_size > 0 and sess.get_providers() == ["CPUExecutionProvider"]
    serialized = (tiny_dir / "confidence.onnx").read_bytes()
    assert [i.name for i in inference_session(serialized).get_inputs()] == [i.name for i in sess.get_inputs()]


@pytest.mark.parametrize("threads", [0, -1, 1.5, True, "2"])
def test_bad_threads(threads):
    with pytest.raises(ValueError, match="threads must be None or an integer >= 1"):
        session_options(threads)


def test_bad_optimization_level():
    with pytest.raises(ValueError, match="optimization 'max' is not one of"):
        session_options(optimization="max")


def test_the_verifier_opens_its_graphs_with_them(tiny_dir):
    from runtime import Verifier

    v = Verifier(tiny_dir, threads=1, memory_arena=False)
    for sess in v._sessions.values():
        so = sess.get_session_options()
        assert so.intra_op_num_threads == 1 and so.get_session_config_entry(SPIN) == "0"
        assert not so.enable_cpu_mem_arena
    spin = Verifier(tiny_dir, threads=1, spinning=True)
    assert all(s.get_session_options().get_session_config_entry(SPIN) == "1" for s in spin._sessions.values())
