"""No import cycles among the project's modules, counting imports inside functions (which hide cycles at run time)."""
from import_graph import cycles, import_graph, module_files


def test_the_graph_sees_function_level_imports():
    graph = import_graph()
    assert len(module_files()) > 100
    # a stage imports its library inside `run` only (so that `drivever --help` stays fast)
    assert "calibration.calibrate" in graph["stages.calibrate"]
    assert "browser.site" in graph["stages.browse"]


def test_a_cycle_is_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    found = cycles(import_graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)
