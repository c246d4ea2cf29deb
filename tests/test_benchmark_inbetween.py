"""The in-betweening benchmark's own logic: the sampler comparison and the jerk per distance to
the keys (the sampling itself is covered by test_shipped_model)."""
import numpy as np
import pytest
from helpers import load_script

from scenemi.core.motion import Motion
from scenemi.core.skeleton import Skeleton


@pytest.fixture(scope="module")
def bench():
    return load_script("benchmarks/inbetween.py", "bench_inbetween")


def test_respaced_loses_only_when_worse(bench):
    assert not bench.loses("mpje_all", 0.02, 0.05, None)          # better: not a loss
    assert bench.loses("mpje_all", 0.056, 0.05, None)             # 12% worse
    assert not bench.loses("mpje_all", 0.054, 0.05, None)         # 8% worse
    assert not bench.loses("collision_frame_ratio", 0.00005, 0.0, None)   # below the floor of 1e-4
    # jerk: further from the truth's by more than 10% of it
    assert bench.loses("jerk", 100.0, 75.0, 72.0) and not bench.loses("jerk", 75.0, 100.0, 72.0)
    assert not bench.loses("jerk", 65.0, 72.0, 72.0)              # 7 below the truth's 72: within 10%
    summary = {"clean_15": {"scenemi_1000_steps": {"mpje_all": 0.05, "jerk": 110.0},
                            "scenemi_100_steps_same_windows": {"mpje_all": 0.03, "jerk": 90.0},
                            "ground_truth_same_windows": {"mpje_all": 0.0, "jerk": 72.0}}}
    (c,) = bench.checks(summary, 100)
    assert c["pass"] and c["detail"] == "none lost"
    summary["clean_15"]["scenemi_100_steps_same_windows"]["mpje_all"] = 0.06
    (c,) = bench.checks(summary, 100)
    assert not c["pass"] and "mpje_all" in c["detail"] and "jerk" not in c["detail"]


def test_jerk_by_key_distance_finds_a_kink(bench):
    sk = Skeleton.default()
    T = 61
    tr = np.zeros((T, 3))
    tr[:, 0] = np.linspace(0, 1, T)
    tr[30, 0] += 0.01                                   # one frame out of line, at the key 30
    m = Motion(np.tile(np.eye(3), (T, 22, 1, 1)), tr, sk, 30.0, None, {})
    by = bench.jerk_by_key_distance([m], np.array([30]))
    # the spans around 30 hold the 1 cm step (3 * 0.01 * 30^3 = 810 m/s^3), the rest is a line
    assert by["0.5"] == pytest.approx(810.0, rel=1e-3) and by["1.5"] == pytest.approx(270.0, rel=1e-3)
    assert by["5.5"] == pytest.approx(0.0, abs=1e-6)


def test_held_out_checks_and_compare(bench, tmp_path):
    def s(mpje_all, mpje_key=0.01, jerk=100.0, fs=0.2):
        return {"mpje_all": mpje_all, "mpje_key": mpje_key, "jerk": jerk, "foot_skating": fs}
    summary = {"noisy_15": {"ground_truth": s(0.0, 0.0, 120.0, 0.20), "interpolation": s(0.035, 0.018, 60.0, 0.1),
                            "scenemi_no_scene": s(0.030, 0.017, 100.0, 0.22), "scenemi_no_scene_raw": s(0.03)},
               "clean_60": {"ground_truth": s(0.0), "interpolation": s(0.15, 0.0),
                            "scenemi_no_scene": s(0.16, 0.011), "scenemi_no_scene_raw": s(0.17)},
               "noisy_3": {"ground_truth": s(0.0), "interpolation": s(0.019, 0.021),
                           "scenemi_no_scene": s(0.026, 0.025), "scenemi_no_scene_raw": s(0.026)}}
    got = {c["check"]: c["pass"] for c in bench.held_out_checks(summary)}
    assert got == {"noisy_15: MPJE-all below interpolation's": True,
                   "noisy_15: jerk within 25% of the truth's": True,       # 100 vs 120: 17%
                   "noisy_15: foot skating within 0.03 of the truth's": True,
                   "clean_60: MPJE-all below interpolation's": False,      # 0.16 vs 0.15
                   "clean_60: MPJE key below 2 cm": True,
                   "noisy_3: MPJE-all below the noisy keys' own error": False}   # 0.026 vs 0.021
    f = tmp_path / "r.json"
    f.write_text(__import__("json").dumps({"model": "x/m.safetensors", "label": "m", "set": "cmu", "split": "test",
                                           "windows": 5, "summary": summary,
                                           "held_out_checks": bench.held_out_checks(summary)}))
    table = bench.compare([f])
    assert "| m | cmu | 5 | clean_60 | 0.1500 | 0.1600 | 0.1700 |" in table
    assert "m, cmu: 4 of 6 held-out targets" in table
