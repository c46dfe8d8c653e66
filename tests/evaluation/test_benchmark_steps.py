"""The benchmark's steps as a resumable whole: a finished run invoked again must find every stage up to date, so no
step may write into what an earlier step's output checksum covers (evaluation.stage_cache.Output)."""
from pathlib import Path

import pytest

from evaluation.run_layout import SCALES, Paths
from stages.benchmark import BenchmarkOptions, steps


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


@pytest.mark.parametrize("scene_filter", [None, "all", "challenging"])
@pytest.mark.parametrize("scale", sorted(SCALES))
def test_no_step_writes_into_an_earlier_steps_output(tmp_path, scale, scene_filter):
    run = tmp_path / "run"
    all_steps = steps(BenchmarkOptions(out=run, scale=scale, scene_filter=scene_filter), Paths(run))
    assert any(st.name == "world" for st in all_steps)
    for i, earlier in enumerate(all_steps):
        for later in all_steps[i + 1:]:
            for made in earlier.outputs:
                for out in later.outputs:
                    if not _inside(out.path, made.path):
                        continue
                    top = out.path.relative_to(made.path).parts[:1]
                    assert top and top[0] in made.exclude, (
                        f"{later.name} writes {out.path.relative_to(run)} inside {earlier.name}'s output "
                        f"{made.path.relative_to(run)}: a finished run would redo {earlier.name} when invoked again")


def test_the_full_scale_unfiltered_subset_is_outside_the_data_root(tmp_path):
    run = tmp_path / "run"
    (step,) = [st for st in steps(BenchmarkOptions(out=run, scale="full"), Paths(run)) if st.name == "unfiltered-logs"]
    (out,) = step.outputs
    assert out.path == run / "scene_filters" / "navtest-first-100-logs.json"
