"""Pinned trajectories (``tests/pinned_trajectories.py``): one 100-step closed loop per task and one
with every impairment layer on, rerun against the poses, map cell counts and actions recorded in
``tests/data/pinned_trajectories.json`` (positions to 1e-6 m). Runs only on the CPU kind the file
was made on: learned trials differ between instruction sets."""

import json

import numpy as np
import pytest
from pinned_trajectories import CASES, PINNED, cpu_kind, run

PIN = json.loads(PINNED.read_text())


def test_every_case_is_pinned():
    assert set(PIN["cases"]) == set(CASES)


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_trajectory_is_as_pinned(case):
    if cpu_kind() != PIN["cpu"]:
        pytest.skip(f"pinned on {PIN['cpu']}, this CPU is {cpu_kind()}")
    want, got = PIN["cases"][case], run(case)
    assert got["network_sha256"] == want["network_sha256"], (
        f"{want['network']}'s weights changed since commit {PIN['commit']}: re-pin "
        "(python tests/pinned_trajectories.py) and say why"
    )
    for w, g in zip(want["poses"], got["poses"], strict=True):
        np.testing.assert_allclose(g["positions"], w["positions"], atol=1e-6, rtol=0)
        np.testing.assert_allclose(g["headings"], w["headings"], atol=1e-6, rtol=0)
    assert got["map_cells"] == want["map_cells"]
    np.testing.assert_allclose(got["action_sums"], want["action_sums"], atol=1e-5, rtol=0)
    assert got["final_error"] == pytest.approx(want["final_error"], abs=1e-6)
