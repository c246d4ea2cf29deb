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
