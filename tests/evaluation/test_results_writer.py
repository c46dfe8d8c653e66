"""Tables on hand-made evaluation arrays, and the results document."""
import re

import numpy as np
import pytest

from evaluation import tables
from evaluation.evaluate import EPDMS_SUBSCORES, PDMS_SUBSCORES, EvalOptions, variant_names
from evaluation.stage_cache import StageRecord
from evaluation.results_writer import machine_info, write_results
from evaluation.tables import PlannerEval

OPTS = EvalOptions(thresholds=(0.0, 0.75), alphas=(0.5,), max_steps=2, best_of=2)


def fake_eval(n=40, gain=0.01, seed=0):
    """Original PDMS 0.8 per scene (+ scene noise); DriveVer adds `gain` on every scene."""
    rng = np.random.default_rng(seed)
    names = variant_names(OPTS, int8=False)
    v = len(names)
    base = 0.8 + rng.uniform(-0.1, 0.1, n)
    score = np.repeat(base[:, None], v, axis=1)
    col = {k: i for i, k in enumerate(names)}
    score[:, col["drivever-fp32"]] += gain
    score[:, col["no-confidence"]] -= 0.05
    score[0, :] = np.nan  # one unscorable scene
    scores = {}
    for m, subs in (("pdms", PDMS_SUBSCORES), ("epdms", EPDMS_SUBSCORES)):
        scores[f"{m}/score"] = score.copy()
        for s in subs:
            scores[f"{m}/{s}"] = np.ones((n, v))
    gated = np.zeros(n, bool)
    gated[: n // 4] = True
    return {"names": names, "tokens": [f"t{i}" for i in range(n)], "scores": scores,
            "trajectories": np.zeros((n, v, 8, 3), np.float32),
            "gated_fp32": gated, "gated_int8": np.zeros(n, bool), "gated_blank": gated.copy(),
            "gated_residual": gated.copy(), "p_fp32": np.full(n, 0.5), "p_blank": np.full(n, 0.4),
            "iter_steps": np.ones(n), "latency": {"fp32/total": np.full(n, 20.0), "fp32/encoder": np.full(n, 15.0),
                                                  "fp32/preprocess": np.full(n, 2.0),
                                                  "fp32/confidence": np.full(n, 1.0),
                                                  "fp32/refinement": np.where(gated, 2.0, 0.0),
                                                  "iter-1/heads": np.full(n, 1.0), "iter-2/heads": np.full(n, 2.0),
                                                  "bestofn/heads": np.full(n, 3.0)}}


def test_tables_on_known_numbers():
    pe = PlannerEval("ego-mlp", fake_eval(), n_boot=200, seed=0)
    assert pe.n == 39 and pe.failed == 1
    t1 = tables.main_table([pe], "pdms")
    row = next(r for r in t1.splitlines() if "DriveVer (FP32)" in r)
    assert "+1.00 [+1.00, +1.00]" in row and "23.1%" in row  # constant gain: zero-width CI; 9 of 39 refined
    assert "INT8 not available" in t1
    assert all(s in t1.splitlines()[0] for s in ("NC", "DAC", "TTC", "C", "EP", "PDMS"))
    t2 = tables.main_table([pe], "epdms")
    assert all(s in t2.splitlines()[0] for s in ("DDC", "TLC", "LK", "HC", "EC", "EPDMS"))
    gate = tables.gate_table([pe])
    assert "-5.00 [-5.00, -5.00]" in gate
    assert "p_th = 0.75" in tables.sweep_table([pe], "thr", OPTS.thresholds, "p_th")
    lat = tables.latency_table([pe])
    assert "| FP32 | 2.00 (2.00) | 15.00 (15.00) | 1.00 (1.00) | 2.00 (2.00) | 20.00 (20.00) |" in lat
    assert "K = 2" in tables.scaling_table([pe], 2)
    assert "ego-mlp" in tables.summary_text([pe])
    for t in (t1, t2, gate, tables.image_table([pe]), tables.target_table([pe])):  # well-formed Markdown
        widths = {len(re.findall(r"(?<!\\)\|", line)) for line in t.splitlines()}
        assert len(widths) == 1


def test_results_document(tmp_path):
    fig = tmp_path / "src" / "gain.png"
    fig.parent.mkdir()
    fig.write_bytes(b"\x89PNG fake")
    out = tmp_path / "docs" / "results.md"
    records = [StageRecord("world", False, 12.5, 12.6, [["drivever", "world", "--out", "X"],
                                                        ["drivever", "world", "--out", "Y"]]),
               StageRecord("dataset", True, 300.0, 0.2, [])]
    cmd = ["drivever", "benchmark", "--out", "/tmp/run dir", "--scale", "small"]
    write_results(out, title="T", command_line=cmd, seeds={"world": 0, "bootstrap": 3}, scale={"name": "small"},
                  records=records, sections=[("Table 1", "| a |\n|---|\n| 1 |\n\n![g](FIG:gain.png)")],
                  figures=[fig], wall_s=312.0, notes=["a note"], run_dir="/tmp/run dir")
    text = out.read_text()
    assert "drivever benchmark --out '/tmp/run dir' --scale small" in text  # the exact, shell-quoted command
    assert "world 0, bootstrap 3" in text and "5.2 min" in text
    assert "| world | 12.5 s | ran | 2 x `world` |" in text
    assert "| dataset | 5.0 min | reused (0.2 s check) |  |" in text
    # every command in full, in order, run inside the run folder
    assert "```bash\ncd '/tmp/run dir'\n# world\ndrivever world --out X\ndrivever world --out Y\n# dataset\n```" in text
    assert "| **all stages** | **5.2 min** | | |" in text  # 12.5 s + 300 s, as made (a resumed run's full cost)
    assert "![g](results_figures/gain.png)" in text and (tmp_path / "docs" / "results_figures" / "gain.png").is_file()
    assert "> a note" in text and "## Table 1" in text
    assert "machine:" in text and "numpy" in text
    assert [p.name for p in out.parent.iterdir() if p.name.endswith(".tmp")] == []


def test_machine_info():
    m = machine_info()
    assert m["logical_cores"] >= 1 and "numpy" in m["packages"] and m["python"]


def test_code_revision_ignores_the_document_being_written(tmp_path):
    import shutil
    import subprocess

    from evaluation.results_writer import code_revision

    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false"]
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "docs").mkdir()
    (tmp_path / "code.py").write_text("x = 1\n")
    (tmp_path / "docs" / "results.md").write_text("old\n")
    subprocess.run(git + ["add", "-A"], cwd=tmp_path, check=True)
    subprocess.run(git + ["commit", "-qm", "init"], cwd=tmp_path, check=True)
    assert "local changes" not in code_revision(tmp_path)
    (tmp_path / "docs" / "results.md").write_text("new\n")
    assert code_revision(tmp_path).endswith(" + local changes")
    assert "local changes" not in code_revision(tmp_path, ignore=(tmp_path / "docs" / "results.md",))
    (tmp_path / "code.py").write_text("x = 2\n")
    assert code_revision(tmp_path, ignore=(tmp_path / "docs" / "results.md",)).endswith(" + local changes")


def test_planner_table_is_the_paired_difference_of_the_originals():
    from evaluation.tables import planner_table

    a = fake_eval(seed=1)
    b = fake_eval(seed=1)
    b["scores"]["pdms/score"] = b["scores"]["pdms/score"] - 0.1  # planner B: 10 points lower on every scene
    evals = [PlannerEval("mini-drivor", a, n_boot=200, seed=0), PlannerEval("mini-drivor-blank", b, n_boot=200, seed=0)]
    table = planner_table(evals, pairs=(("mini-drivor", "mini-drivor-blank"), ("mini-drivor", "absent")))
    rows = [r for r in table.splitlines() if r.startswith("| mini-drivor |")]
    assert len(rows) == 1  # pairs with a planner that was not evaluated are left out
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[1] == "mini-drivor, blank cameras" and cells[4] == "+10.00 [+10.00, +10.00]" and cells[5] == "39"
    other = fake_eval(seed=1)
    other["tokens"] = other["tokens"][::-1]
    with pytest.raises(ValueError, match="different scenes"):
        planner_table([evals[0], PlannerEval("ego-mlp", other, n_boot=200, seed=0)])


def test_scene_filter_table_counts_and_means_per_scenario():
    def scene(scenario, cv, human, kept):
        return {"scenario": scenario, "cv_pdms": cv, "human_pdms": human, "kept": kept, "log": "L", "reason": ""}

    f = {"scenes": {"a": scene("cut_in", 0.2, 1.0, True), "b": scene("cut_in", 0.9, 1.0, False),
                    "c": scene("curve", 0.4, 0.9, True), "d": scene("curve", 0.0, 0.8, True),
                    "e": scene("following", 1.0, 1.0, False)}}
    t = tables.scene_filter_table({"navtest": f})
    assert "| navtest | cut_in | 2 | 1 | 50.0% | 33.3% | 20.00 | 100.00 |" in t
    assert "| navtest | curve | 2 | 2 | 100.0% | 66.7% | 20.00 | 85.00 |" in t
    assert "| navtest | following | 1 | 0 | 0.0% | 0.0% | — | — |" in t
    assert "| navtest | **all** | 5 | 3 | 60.0% | 100.0% | 20.00 | 90.00 |" in t


def test_scenario_table_means_per_scenario_and_drivever_gain():
    a = fake_eval(n=6, gain=0.02, seed=2)
    s = a["scores"]["pdms/score"]
    s[1:, :] = 0.5  # scenes 1-5: original 0.5; scene 0 stays unscorable
    col = {k: i for i, k in enumerate(a["names"])}
    s[1:, col["drivever-fp32"]] = [0.52, 0.52, 0.6, 0.6, 0.6]  # cut_in +2 points, curve +10
    b = fake_eval(n=6, seed=2)
    b["scores"]["pdms/score"][1:, :] = [[0.1], [0.3], [1.0], [0.0], [0.5]]  # DriveVer equal to the original
    evals = [PlannerEval("ego-mlp", a, n_boot=100, seed=0), PlannerEval("constant-velocity", b, n_boot=100, seed=0)]
    scenario_of = {"t0": "cut_in", "t1": "cut_in", "t2": "cut_in", "t3": "curve", "t4": "curve", "t5": "curve"}
    t = tables.scenario_table(evals, scenario_of)
    assert "| cut_in | 2 | 50.0 (+2.0) | 20.0 (+0.0) |" in t  # the unscorable scene t0 is not counted
    assert "| curve | 3 | 50.0 (+10.0) | 50.0 (+0.0) |" in t
    assert "| **all** | 5 | 50.0 (+6.8) | 38.0 (+0.0) |" in t
    with pytest.raises(ValueError, match="no scenario"):
        tables.scenario_table(evals, {"t0": "cut_in"})
