"""Import of the official NAVSIM scorer's CSV."""
import math

import pytest

from scoring.official_csv import read_official_csv

V1 = """,token,valid,no_at_fault_collisions,drivable_area_compliance,driving_direction_compliance,ego_progress,time_to_collision_within_bound,comfort,score
0,aaaa,True,1.0,1.0,1.0,0.8,1.0,1.0,0.9166666
1,bbbb,False,,,,,,,
2,average,True,1.0,1.0,1.0,0.8,1.0,1.0,0.9166666
"""
V2 = """token,valid,no_at_fault_collisions,drivable_area_compliance,driving_direction_compliance,traffic_light_compliance,ego_progress,time_to_collision_within_bound,lane_keeping,history_comfort,two_frame_extended_comfort,score
cccc,True,1.0,1.0,0.5,1.0,1.0,1.0,0.0,1.0,,0.4
"""


def test_v1_rows_failed_and_average(tmp_path):
    p = tmp_path / "v1.csv"
    p.write_text(V1)
    s = read_official_csv(p)
    assert s.metric == "pdms-v1.1"
    assert set(s.scores) == {"aaaa", "bbbb"}  # the average row is dropped
    assert s.scores["aaaa"]["EP"] == 0.8 and s.scores["aaaa"]["PDMS"] == pytest.approx(0.9166666)
    assert math.isnan(s.scores["bbbb"]["PDMS"]) and s.num_failed == 1


def test_v2_detected_and_missing_ec_is_nan(tmp_path):
    p = tmp_path / "v2.csv"
    p.write_text(V2)
    s = read_official_csv(p)
    assert s.metric == "epdms-v2"
    assert s.scores["cccc"]["DDC"] == 0.5 and math.isnan(s.scores["cccc"]["EC"])


def test_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_official_csv(tmp_path / "none.csv")
    p = tmp_path / "bad.csv"
    p.write_text(V1.replace("0.9166666\n1", "zzz\n1", 1))
    with pytest.raises(ValueError, match="line 2: column 'score'"):
        read_official_csv(p)
    q = tmp_path / "notoken.csv"
    q.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="no 'token' column"):
        read_official_csv(q)
