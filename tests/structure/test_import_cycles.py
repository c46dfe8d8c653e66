"""No import cycles among the project's modules, counting imports inside functions (which hide cycles at run time)."""
from import_graph import cycles, import_graph, module_files


def test_the_graph_sees_function_level_imports():
    graph = import_graph()
    assert len(module_files()) > 100
    # evaluation.pipeline imports its stages inside functions only
    assert "dataset.dataset_commands" in graph["evaluation.pipeline"]
    assert "browser.commands" in graph["evaluation.pipeline"]


def test_a_cycle_is_found():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    found = cycles(import_graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)
