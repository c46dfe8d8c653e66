"""The folder-level import graph (imports inside functions count): no cycles, the library layers import no stage,
runtime/ imports no other folder, and every edge runs down the layer picture in the README's "Layout"."""
import re
from collections import Counter

from import_graph import PACKAGES, REPO, cycles, import_graph

LIBRARIES = ("scenes", "scoring", "runtime", "parallel", "navsim_import", "dataset", "models", "export",
             "calibration", "profiling", "evaluation", "browser")


def folder_graph() -> dict[str, Counter]:
    """folder -> Counter of the folders its modules import (module imports across folders, counted)."""
    graph = {p: Counter() for p in PACKAGES}
    for mod, deps in import_graph().items():
        a = mod.split(".")[0]
        for d in deps:
            b = d.split(".")[0]
            if a != b:
                graph[a][b] += 1
    return graph


def readme_layers() -> list[list[str]]:
    """The README's layer picture: folders per line, top line first."""
    text = (REPO / "README.md").read_text()
    m = re.search(r"<!-- layers -->\s*```text\n(.*?)```", text, re.S)
    assert m, "README.md has no <!-- layers --> picture"
    return [re.findall(r"([a-z_]+)/", line) for line in m.group(1).splitlines() if "/" in line]


def test_a_folder_cycle_is_found():
    assert cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]


def test_no_folder_level_cycles():
    found = cycles({a: set(deps) for a, deps in folder_graph().items()})
    assert not found, "folder cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_libraries_import_no_stage_and_the_runtime_no_other_folder():
    graph = folder_graph()
    for lib in LIBRARIES:
        assert not {"stages", "drivever"} & set(graph[lib]), (lib, dict(graph[lib]))
    assert not graph["runtime"], dict(graph["runtime"])
    assert set(graph["drivever"]) <= {"stages", "parallel"}, dict(graph["drivever"])


def test_every_edge_runs_down_the_readme_picture():
    layers = readme_layers()
    level = {f: i for i, line in enumerate(layers) for f in line}
    assert sorted(level) == sorted(PACKAGES), (sorted(level), sorted(PACKAGES))
    up = [(a, b) for a, deps in folder_graph().items() for b in deps if level[b] <= level[a]]
    assert not up, f"imports that do not run down the README's layers: {up}"
