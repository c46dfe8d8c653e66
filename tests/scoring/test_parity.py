"""Parity with the official NAVSIM results: every golden scene of both shared sets, every listed quantity."""

import argparse
import shlex

import pytest

from scoring.golden import require_golden_dir
from scoring.parity import run_parity
from stages import parity as parity_stage
from stages.parity import ParityOptions

V1_DIR, V2_DIR = require_golden_dir("pdms-v1.1"), require_golden_dir("epdms-v2")


@pytest.fixture(scope="module")
def report():
    return run_parity(V1_DIR, V2_DIR)


def test_full_pipeline_agrees_with_official_results(report):
    assert report.ok, report.to_text()
    assert report.scenes == {"pdms-v1.1": 26, "epdms-v2": 12}
    assert report.candidates == {"pdms-v1.1": 113, "epdms-v2": 36}


def test_every_listed_quantity_is_compared(report):
    v1, v2 = report.sets["pdms-v1.1"], report.sets["epdms-v2"]
    for q in ("NC", "DAC", "DDC", "TTC", "C", "EP", "PDMS", "progress_raw_m", "at_fault_collision_step",
              "ttc_violation_step", "ego_areas.multiple_lanes", "comfort.ok", "simulated_states", "ego_corners"):
        assert v1[q].cases > 0 and v1[q].agreements == v1[q].cases, q
    for q in ("NC", "DAC", "DDC", "TLC", "TTC", "LK", "HC", "EP", "EPDMS_without_EC", "EPDMS (EC = 1)",
              "human_filter.overridden", "lane_keeping.first_fail_step", "red_light_overlap_steps",
              "history_comfort.ok", "progress_raw_m", "simulated_states", "ego_corners"):
        assert v2[q].cases > 0 and v2[q].agreements == v2[q].cases, q


def test_metrics_alone_on_official_states():
    rep = run_parity(V1_DIR, V2_DIR, use_golden_states=True)
    assert rep.ok, rep.to_text()


def test_report_renders(report):
    md = report.to_markdown()
    assert "3e8291b" in md and "0a380a9" in md and "shapely" in md and "| NC |" in md
    assert "ALL AGREE" in report.to_text()


def _shifted(cache, d: float):
    """The scene moved by (d, d) m: map, objects, ego, centerline and reference (golden README robustness)."""
    from dataclasses import replace


    from scenes.metric_cache import MapPolygon

    ego = cache.ego_state.copy()
    ego[:2] += d
    ref = cache.pdm_closed_trajectory.copy()
    ref[:, :2] += d
    cl = cache.centerline.copy()
    cl[:, :2] += d
    obs = replace(cache.observation, x=cache.observation.x + d, y=cache.observation.y + d)
    past = cache.past_trajectory
    if past is not None:
        st = past.states.copy()
        st[:, :2] += d
        past = replace(past, states=st)
    polys = tuple(MapPolygon(p.id, p.type, p.polygon + d) for p in cache.map_polygons)
    return replace(cache, ego_state=ego, pdm_closed_trajectory=ref, centerline=cl, observation=obs,
                   past_trajectory=past, map_polygons=polys)


@pytest.mark.parametrize("d", [1e-5, -1e-5])
def test_discrete_outcomes_robust_to_a_small_shift(d):
    """The READMEs state every discrete outcome is unchanged when the scene moves by 1e-5 m."""
    from scoring.golden import load_golden_dir
    from scoring.pdm_score import score_candidates

    for directory in (V1_DIR, V2_DIR):
        for g in load_golden_dir(directory):
            r = score_candidates(_shifted(g.cache, d), g.candidate_array(), g.metric)
            keys = ("NC", "DAC", "DDC", "TTC", "C") if g.metric == "pdms-v1.1" else \
                ("NC", "DAC", "DDC", "TLC", "TTC", "LK", "HC")
            for i, name in enumerate(g.names):
                exp = g.expected[name]
                for k in keys:
                    assert r.subscores[k][i] == exp["scores"][k], (g.scene_id, name, k)
                step = exp["at_fault_collision_step"]
                assert r.at_fault_collision_step[i] == (-1 if step is None else step), (g.scene_id, name)
                step = exp["ttc_violation_step"]
                assert r.ttc_violation_step[i] == (-1 if step is None else step), (g.scene_id, name)
                if g.metric == "epdms-v2":
                    assert round(float(r.score[i]), 3) == round(exp["EPDMS_without_EC"], 3), (g.scene_id, name)


def test_reference_knot0_off_the_ego_pose_agrees():
    """pdms-v1.1-knot0: the reference starts off the ego pose, as in a real cache; its knots are used as stored."""
    rep = run_parity(require_golden_dir("pdms-v1.1-knot0"))
    assert rep.ok, rep.to_text()
    label = "pdms-v1.1 (pdms-v1.1-knot0)"
    assert rep.scenes == {label: 8} and rep.candidates == {label: 56}
    stats = rep.sets[label]
    for q in ("EP", "PDMS", "reference_in_pair.simulated_states", "reference_in_pair.progress_raw_m",
              "input_states", "simulated_states"):
        assert stats[q].cases > 0 and stats[q].agreements == stats[q].cases, q


def test_the_stage_writes_a_report_headed_by_its_own_command(tmp_path, capsys):
    """`drivever parity --out` records the command of its options (not of whatever process ran it); that command,
    parsed again, gives the same options. --golden-states scores the official simulated states."""
    o = ParityOptions(golden=(require_golden_dir("pdms-v1.1-knot0"),), golden_states=True, out=tmp_path / "p.md")
    assert parity_stage.main(o) == 0
    assert "ALL AGREE" in capsys.readouterr().out
    md = (tmp_path / "p.md").read_text()
    command = md.split("Produced by `", 1)[1].split("`", 1)[0]
    assert command == " ".join(parity_stage.STAGE.command_line(o))
    argv = shlex.split(command)
    assert argv[:4] == ["drivever", "parity", "--golden", str(o.golden[0])] and "--golden-states" in argv
    parser = parity_stage.STAGE.add_arguments(argparse.ArgumentParser())
    assert parity_stage.STAGE.parse(parser.parse_args(argv[2:])) == o
    assert "mode: golden-states" in md


def test_the_stage_needs_a_golden_set_or_a_complete_cache_check():
    with pytest.raises(ValueError, match="--golden"):
        parity_stage.run(ParityOptions())
    with pytest.raises(ValueError, match="--plans"):
        parity_stage.run(ParityOptions(cache=V1_DIR))
