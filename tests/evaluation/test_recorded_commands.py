"""The benchmark's recorded commands run as written: replayed one by one inside a new folder, they write what the
run's stages wrote (the world and dataset byte for byte; every output exists)."""
import json
import shlex

from drivever.cli import main
from evaluation.stage_cache import tree_sha256


def test_the_results_document_lists_every_stage_command(small_benchmark):
    run = small_benchmark / "run"
    text = (small_benchmark / "out" / "results.md").read_text()
    block = text.split("## The stages' commands", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    listed = [shlex.split(line) for line in block.strip().splitlines()[1:] if not line.startswith("#")]
    manifests = sorted((run / "stages").glob("*.json"))
    recorded = [c for m in manifests if not m.name.endswith(".attempt.json")
                for c in json.loads(m.read_text())["commands"]]
    assert listed and sorted(map(tuple, listed)) == sorted(map(tuple, recorded))
    assert all(c[0] == "drivever" for c in listed)


def test_replayed_commands_write_what_the_stages_wrote(small_benchmark, tmp_path, monkeypatch):
    """Copied from the document and run in order in an empty folder (no benchmark), they rebuild the run."""
    run = small_benchmark / "run"
    text = (small_benchmark / "out" / "results.md").read_text()
    block = text.split("## The stages' commands", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    commands = [shlex.split(line) for line in block.strip().splitlines()[1:] if not line.startswith("#")]
    monkeypatch.chdir(tmp_path)
    for cmd in commands:
        assert main(cmd[1:]) == 0, cmd
    assert tree_sha256(tmp_path / "data") is not None
    for sub in ("navsim_logs", "sensor_blobs", "metric_cache", "maps", "scene_filters"):
        if (run / "data" / sub).exists():
            assert tree_sha256(tmp_path / "data" / sub) == tree_sha256(run / "data" / sub), sub
    assert tree_sha256(tmp_path / "dataset", exclude=("token_cache", "timings")) == \
        tree_sha256(run / "dataset", exclude=("token_cache", "timings"))
    for planner in ("constant-velocity", "human", "pdm-closed"):  # no training behind these plans
        assert tree_sha256(tmp_path / "plans" / f"{planner}.npz") == tree_sha256(run / "plans" / f"{planner}.npz")
    for m in (run / "stages").glob("*.json"):
        if m.name.endswith(".attempt.json"):
            continue
        for out in json.loads(m.read_text())["outputs"]:
            assert (tmp_path / out).exists(), (m.stem, out)
