"""The robustness protocol: trials on shared starts, bad sweeps named, a report from rows."""

import json

import numpy as np
import pytest

from bulletform.evaluation.protocol import load_protocol
from bulletform.evaluation.robustness import (
    build_robustness_trials,
    write_robustness_figure,
    write_robustness_summary,
)
from bulletform.metrics import recovery_time

CFG = {
    "kind": "robustness",
    "controllers": ["triangulation", "expert"],
    "sizes": [5],
    "trials": 2,
    "duration_s": 10.0,
    "sweeps": [
        {"field": "packet_loss", "values": [0.0, 0.3]},
        {"field": "lidar_noise_std_m", "values": [0.1]},
        {"field": "stops", "values": [[], [{"robot": 1, "at_s": 5.0}]]},
    ],
}


def test_trials_share_starts_and_the_clean_point_runs_once():
    trials = build_robustness_trials(CFG)
    # packet loss 0 and no stops are both the clean env: one set of trials for them
    points = {t.impairments for t in trials}
    assert points == {
        "",
        '{"packet_loss": 0.3}',
        '{"lidar_noise_std_m": 0.1}',
        '{"stops": [{"at_s": 5.0, "robot": 1}]}',
    }
    assert len(trials) == 4 * 2 * 2  # points x starts x controllers
    assert {t.seed for t in trials} == {3500, 3501}  # base_seed + 100 N + s for every point


def test_points_that_change_nothing_share_the_clean_trials():
    """The default env's own σ (0.03 m) and dropout (0) given again, and bursts of a channel that
    loses nothing, are the clean env (tests/test_impairments.py checks the maps are the same)."""
    sweeps = [
        {"field": "lidar_noise_std_m", "values": [0.03, 0.0, 0.1]},
        {"field": "ray_dropout", "values": [0.0, 0.3]},
        {"field": "packet_loss", "values": [0.0, 0.3], "fixed": {"packet_loss_burst_steps": 5}},
    ]
    trials = build_robustness_trials({**CFG, "sweeps": sweeps})
    assert {t.impairments for t in trials} == {
        "",
        '{"lidar_noise_std_m": 0.0}',
        '{"lidar_noise_std_m": 0.1}',
        '{"ray_dropout": 0.3}',
        '{"packet_loss": 0.3, "packet_loss_burst_steps": 5}',
    }
    assert len(trials) == 5 * 2 * 2


@pytest.mark.parametrize(
    "change, match",
    [
        ({"sweeps": [{"field": "sigma", "values": [0.1]}]}, r"sweeps\[0\].field"),
        ({"sweeps": [{"field": "packet_loss", "values": [1.5]}]}, "packet_loss"),
        ({"sweeps": [{"field": "stops", "values": [[{"robot": 7, "at_s": 1.0}]]}]}, "robot 7"),
        ({"sweeps": [{"field": "stops", "values": [[{"robot": 1, "at_s": 11.0}]]}]}, "outside"),
        ({"sweeps": [{"field": "packet_loss", "values": []}]}, "values"),
        ({"sweeps": []}, "sweeps"),
        ({"controllers": []}, "controllers"),
        ({"trials": 0}, "trials"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_protocols_are_named_before_anything_runs(change, match):
    with pytest.raises(ValueError, match=match):
        build_robustness_trials({**CFG, **change})


def test_the_committed_protocol_loads_and_builds():
    cfg = load_protocol("evaluate/robustness.toml")
    trials = build_robustness_trials(cfg)
    assert {t.num_robots for t in trials} == {5, 9} and len({t.seed for t in trials}) == 20
    assert {t.controller for t in trials} == {
        "triangulation",
        "triangulation-paper",
        "modular",
        "expert",
    }


def test_the_committed_partial_protocols_are_parts_of_the_full_ones():
    """evaluate/<protocol>-<part>.toml ran first into the folder the full protocol resumes into: each of
    their trials must be a trial of the full protocol (same key), so --resume keeps it."""
    from bulletform.evaluation.scale import build_scale_trials

    pairs = [
        (
            build_robustness_trials,
            "evaluate/robustness-n5.toml",
            "evaluate/robustness.toml",
        ),
        (build_scale_trials, "evaluate/scale-experts.toml", "evaluate/scale.toml"),
        (build_scale_trials, "evaluate/scale-learned.toml", "evaluate/scale.toml"),
    ]
    for build, part, full in pairs:
        part_keys = {t.key for t in build(load_protocol(part))}
        full_trials = build(load_protocol(full))
        assert part_keys and part_keys < {t.key for t in full_trials}, part
    n5 = build_robustness_trials(load_protocol("evaluate/robustness-n5.toml"))
    assert {t.num_robots for t in n5} == {5}
    experts = build_scale_trials(load_protocol("evaluate/scale-experts.toml"))
    assert {t.controller for t in experts} == {"expert"}
    assert len(experts) == 2 * (6 * 20 + 3 * 20 + 2 * 5)
    learned = build_scale_trials(load_protocol("evaluate/scale-learned.toml"))
    assert {t.controller for t in learned} == {"triangulation"}
    assert len(learned) == 6 * 20 + 3 * 20 + 2 * 5
    # the full protocol animates the same trial (its first learned controller at N = 20, start 0)
    full = build_scale_trials(load_protocol("evaluate/scale.toml"))
    animated = [(t.key, t.num_robots, t.seed) for t in full if t.animate]
    assert animated == [(t.key, t.num_robots, t.seed) for t in learned if t.animate]
    assert animated[0][1:] == (20, 1000 + 100 * 20)


def test_recovery_time_by_hand():
    t = np.arange(0, 10.5, 0.5)
    e = np.where((t >= 4) & (t < 6.5), 0.3, 0.02)  # a robot stops at 4 s; back below at 6.5 s
    assert recovery_time(t, e, 4.0, 0.1) == pytest.approx(2.5)
    assert recovery_time(t, np.full_like(t, 0.02), 4.0, 0.1) == 0.0
    assert recovery_time(t, np.where(t >= 4, 0.3, 0.0), 4.0, 0.1) is None
    with pytest.raises(ValueError, match="after the last sample"):
        recovery_time(t, e, 11.0, 0.1)


def _row(ctrl, imp, ge, ok, rec=None):
    return {"controller": ctrl, "num_robots": 5, "impairments": imp, "group_error": ge,
            "success_10": ok, "recovery_s_10": rec, "cpu": "X", "cpu_isa": "Y"}  # fmt: skip


def test_the_summary_reads_the_rows_by_point(tmp_path):
    rows = [
        _row("triangulation", "", 0.02, True),
        _row("triangulation", "", 0.04, True),
        _row("triangulation", '{"packet_loss": 0.3}', 0.06, True),
        _row("triangulation", '{"packet_loss": 0.3}', 0.12, False),
        _row("triangulation", '{"stops": [{"at_s": 5.0, "robot": 1}]}', 0.05, True, 3.0),
    ]
    text = write_robustness_summary(rows, tmp_path, "test", CFG)
    assert "| 0 | 100 % (2), 3.00 % [2.50–3.50] |" in text  # median of 2 and 4 %
    assert "| 0.3 | 50 % (2), 9.00 % [7.50–10.50], ×3.00 |" in text
    assert "recovery 3.0 s" in text and "| 0.1 | – |" in text  # no rows for σ = 0.1
    assert json.loads((tmp_path / "results.json").read_text()) == rows
    assert write_robustness_figure(rows, tmp_path, CFG) == "robustness.png"
