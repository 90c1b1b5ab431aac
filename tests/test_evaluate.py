import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bulletform.cli.evaluate import main
from bulletform.evaluation.protocol import Trial, build_trials, run_trials
from bulletform.evaluation.report import trained_with, write_figures, write_summary
from bulletform.graph import gabriel_edges_bruteforce
from bulletform.policy import FormationPolicy
from bulletform.policy.checkpoint import save_policy
from bulletform.recording import EpisodeRecord

EXPERT_TRIALS = [
    Trial("table2", "triangulation", "expert", n, 1000 + s, 4.0, s == 0)
    for n in (4, 5)
    for s in range(2)
]


@pytest.mark.slow
def test_results_do_not_depend_on_worker_count(tmp_path):
    one = run_trials(EXPERT_TRIALS, tmp_path / "w1", workers=1)
    two = run_trials(EXPERT_TRIALS, tmp_path / "w2", workers=2)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "record"} for r in rows]  # noqa: E731
    assert strip(one) == strip(two)


@pytest.mark.slow
@pytest.mark.ray
def test_ray_backend_gives_the_local_results(tmp_path):
    pytest.importorskip("ray")
    local = run_trials(EXPERT_TRIALS, tmp_path / "local", workers=1)
    ray_rows = run_trials(EXPERT_TRIALS, tmp_path / "ray", workers=2, backend="ray")
    strip = lambda rows: [{k: v for k, v in r.items() if k != "record"} for r in rows]  # noqa: E731
    assert strip(local) == strip(ray_rows)
    # records come back from the Ray workers and are written by the driver
    assert (tmp_path / "ray" / "records" / ray_rows[0]["record"]).exists()


def test_unknown_backend_is_refused(tmp_path):
    with pytest.raises(ValueError, match="backend"):
        run_trials(EXPERT_TRIALS, tmp_path, workers=1, backend="slurm")


@pytest.mark.slow
def test_resume_keeps_finished_trials(tmp_path):
    out = tmp_path / "r"
    run_trials(EXPERT_TRIALS[:2], out, workers=1)
    lines = (out / "trials.jsonl").read_text().splitlines()
    (out / "trials.jsonl").write_text("\n".join(lines) + '\n{"key": "cut off')  # interrupted write
    rows = run_trials(EXPERT_TRIALS, out, workers=1, resume=True)
    assert len(rows) == 4
    assert [json.loads(x)["key"] for x in lines] == [r["key"] for r in rows[:2]]


@pytest.mark.slow
def test_report_and_record_round_trip(tmp_path):
    rows = run_trials(EXPERT_TRIALS, tmp_path, workers=1)
    text = write_summary(rows, tmp_path, "test")
    assert "| 5 | 2 |" in text and (tmp_path / "results.json").exists()
    # each row names the CPU it ran on (here: this machine's, read back independently)
    info = Path("/proc/cpuinfo")
    lines = info.read_text().splitlines() if info.exists() else []
    names = [ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("model name")]
    if names:
        cpu = names[0]
        flags = next((ln for ln in lines if ln.startswith("flags")), "").split()
        isa = {r["cpu_isa"] for r in rows}
        assert {r["cpu"] for r in rows} == {cpu} and len(isa) == 1
        assert f"{cpu} / {isa.pop()} (4)" in text
        # the instruction set agrees with the CPU's flags: AVX-512 only where it has avx512f
        assert all(("512" in r["cpu_isa"]) <= ("avx512f" in flags) for r in rows)
        if "avx2" in flags and "avx512f" not in flags:
            assert {r["cpu_isa"] for r in rows} == {"AVX2"}
    figs = write_figures(rows, tmp_path)
    assert all((tmp_path / f).exists() for f in figs)
    rec = EpisodeRecord.load(tmp_path / "records" / rows[0]["record"])
    assert rec.positions.shape[1] == 4 and len(rec.times) == len(rec.errors)
    assert np.isclose(rec.errors[-1], rows[0]["final_error"])
    # rows carry the start and final positions (mm); the final error follows from them by hand:
    # mean over the brute-force Gabriel edges of |d_ij - d*| / d* (triangulation, d* = 2 m)
    assert np.allclose(rows[0]["start_positions"], rec.positions[0], atol=6e-4)
    final = np.array(rows[0]["final_positions"])
    assert np.allclose(final, rec.positions[-1], atol=6e-4)
    ij = gabriel_edges_bruteforce(final)
    d = np.linalg.norm(final[ij[:, 0]] - final[ij[:, 1]], axis=1)
    assert np.isclose(np.mean(np.abs(d - 2.0)) / 2.0, rows[0]["final_error"], atol=2e-3)


def test_bad_record_files_are_named(tmp_path):
    bad = tmp_path / "cut.npz"
    bad.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ValueError, match="cut.npz"):
        EpisodeRecord.load(bad)
    np.savez(tmp_path / "old.npz", version=99)
    with pytest.raises(ValueError, match="old.npz"):
        EpisodeRecord.load(tmp_path / "old.npz")


def test_cli_bad_input(tmp_path, capsys):
    assert main(["--workers", "0"]) == 2
    assert main(["--trials", "-1"]) == 2
    assert main(["--policy", "nonexistent-policy", "--trials", "1"]) == 2
    assert "triangulation, triangulation-paper, line, circle" in capsys.readouterr().err
    torch.manual_seed(0)
    path = tmp_path / "line.pt"
    save_policy(path, FormationPolicy(), {"task": "line"})
    assert main(["--policy", str(path), "--task", "triangulation", "--trials", "1"]) == 2
    assert "trained for 'line'" in capsys.readouterr().err


def test_reports_say_what_team_sizes_the_learned_policy_was_trained_with(tmp_path):
    """The heading comes from the weights' ``trained_num_robots``, not a fixed N = 5."""
    paths = {}
    for name, sizes in (
        ("five", 5),
        ("range", [4, 5, 6, 7]),
        ("list", [4, 9, 12]),
        ("draws", [9, 4, 5, 5, 6, 7, 8, 20]),  # a team_sizes draw list: repeats and any order
    ):
        paths[name] = tmp_path / f"{name}.pt"
        save_policy(
            paths[name], FormationPolicy(), {"task": "triangulation", "trained_num_robots": sizes}
        )
    rows = lambda *names: [{"group": "table2", "controller": str(paths[n])} for n in names]  # noqa: E731
    assert trained_with(rows("five")) == "trained with N = 5"
    assert trained_with(rows("range")) == "trained with N = 4–7"
    assert trained_with(rows("list")) == "trained with N = 4, 9, 12"
    assert trained_with(rows("draws")) == "trained with N = 4, 5, 6, 7, 8, 9, 20"
    scal = [{"group": "scalability", "controller": str(paths["range"])}]
    assert trained_with(rows("five") + scal, ("table2",)) == "trained with N = 5"
    assert trained_with(rows("five") + scal, ("scalability",)) == "trained with N = 4–7"
    assert trained_with(rows("five", "range")) in (
        "trained with N = 5 / N = 4–7",
        "trained with N = 4–7 / N = 5",
    )
    expert = [
        {"group": "table2", "controller": "expert"},
        {"group": "shapes", "controller": "line"},
    ]
    assert trained_with(expert + rows("five")) == "trained with N = 5"
    assert trained_with([{"group": "table2", "controller": str(tmp_path / "gone.pt")}]) == "learned"


def test_expert_one_off_cli(tmp_path, capsys):
    assert (
        main(
            [
                "--controller",
                "expert",
                "--num-robots",
                "4",
                "--trials",
                "2",
                "--duration",
                "5",
                "--workers",
                "1",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "success@10%" in printed
    # the printed summary is also written into --out, with the command and the run's seeds
    summary = (tmp_path / "summary.md").read_text()
    rows = [json.loads(line) for line in (tmp_path / "trials.jsonl").read_text().splitlines()]
    assert [r["seed"] for r in rows] == [1000, 1001]
    assert "--controller expert --num-robots 4 --trials 2" in summary
    assert "seeds 1000–1001): 2 run in" in summary and "0 kept from an earlier run" in summary
    ok = 100 * sum(r["success_10"] for r in rows) / 2
    assert f"success@10% = {ok:.1f} %" in summary
    median = 100 * (rows[0]["group_error"] + rows[1]["group_error"]) / 2  # of two starts
    assert f"median {median:.2f} %" in summary and summary.split("```")[1].strip() in printed


def test_protocol_sizes():
    trials = build_trials(
        {
            "trials": 2,
            "sizes": [4, 5],
            "expert_sizes": [5],
            "scalability_sizes": [12],
            "scalability_trials": 1,
            "shape_trials": 1,
        }
    )
    assert len(trials) == 4 + 2 + 1 + 4
    assert len({t.seed for t in trials if t.group == "table2" and t.controller == "expert"}) == 2
    # one animated trial: the first learned start of N = 5
    gif = [t for t in trials if t.animate]
    assert [(t.num_robots, t.controller, t.seed) for t in gif] == [(5, "triangulation", 1500)]
    assert {t.controller for t in trials if t.group == "scalability"} == {"triangulation"}
    # [policies] scalability names the network of the rows beyond the paper's sizes only
    other = build_trials({"trials": 1, "sizes": [5], "expert_sizes": [], "shape_trials": 1,
                          "scalability_sizes": [12], "policies": {"scalability": "x.pt"}})  # fmt: skip
    by_group = {(t.group, t.task): t.controller for t in other if t.controller != "expert"}
    assert by_group == {
        ("table2", "triangulation"): "triangulation",
        ("scalability", "triangulation"): "x.pt",
        ("shapes", "line"): "line",
        ("shapes", "circle"): "circle",
    }


@pytest.mark.slow
def test_animated_trial_writes_gif_without_changing_results(tmp_path):
    import imageio.v2 as imageio

    torch.manual_seed(0)
    path = tmp_path / "tri.pt"
    save_policy(path, FormationPolicy(), {"task": "triangulation"})
    plain = Trial("table2", "triangulation", str(path), 4, 77, 2.0)
    animated = Trial("table2", "triangulation", str(path), 4, 77, 2.0, animate=True)
    a = run_trials([plain], tmp_path / "a", workers=1)[0]
    b = run_trials([animated], tmp_path / "b", workers=1)[0]
    assert {k: v for k, v in a.items() if k != "animate"} == {
        k: v for k, v in b.items() if k != "animate"
    }
    assert not (tmp_path / "a" / "episode.gif").exists()
    frames = imageio.mimread(tmp_path / "b" / "episode.gif")
    assert len(frames) == 4  # 40 steps of 0.05 s, a frame every 10 steps


@pytest.mark.slow
def test_resume_reruns_trials_of_changed_weights(tmp_path):
    """A finished learned trial is reused only while its policy file is byte-for-byte the same."""
    path = tmp_path / "tri.pt"
    torch.manual_seed(0)
    save_policy(path, FormationPolicy(), {"task": "triangulation"})
    trials = [Trial("table2", "triangulation", str(path), 4, 77, 1.0), EXPERT_TRIALS[0]]
    out = tmp_path / "r"
    first = run_trials(trials, out, workers=1)
    assert first[0]["policy_sha256"] and "policy_sha256" not in first[1]
    again = run_trials(trials, out, workers=1, resume=True)
    assert again == first  # nothing ran again
    assert len((out / "trials.jsonl").read_text().splitlines()) == 2
    torch.manual_seed(1)
    save_policy(path, FormationPolicy(), {"task": "triangulation"})  # other weights, same path
    stats = {}
    new = run_trials(trials, out, workers=1, resume=True, stats=stats)
    assert stats == {"ran": 1, "reused": 1}
    assert new[0]["policy_sha256"] != first[0]["policy_sha256"]
    assert new[0]["final_error"] != first[0]["final_error"]  # it really ran with the new weights
    assert new[1] == first[1]  # the expert trial is kept
    assert len((out / "trials.jsonl").read_text().splitlines()) == 3


@pytest.mark.slow
def test_resume_reruns_trials_of_other_physics(tmp_path, capsys):
    """Rows made on other physics settings or URDFs (or before rows recorded them) run again,
    expert trials included; rows of today's physics are kept."""
    from bulletform.sim.world import physics_signature

    out = tmp_path / "r"
    first = run_trials([EXPERT_TRIALS[0]], out, workers=1)
    assert first[0]["physics"] == physics_signature()
    assert "Hz" in first[0]["physics"] and "urdf" in first[0]["physics"]
    assert physics_signature(240.0, 50) != physics_signature()
    stats = {}
    assert run_trials([EXPERT_TRIALS[0]], out, workers=1, resume=True, stats=stats) == first
    assert stats == {"ran": 0, "reused": 1}
    for older in (
        dict(first[0], physics=physics_signature(240.0, 50)),
        {k: v for k, v in first[0].items() if k != "physics"},
    ):
        (out / "trials.jsonl").write_text(json.dumps(older) + "\n")
        capsys.readouterr()
        again = run_trials([EXPERT_TRIALS[0]], out, workers=1, resume=True, stats=stats)
        assert stats == {"ran": 1, "reused": 0} and "or physics" in capsys.readouterr().out
        assert again == first  # same physics, same trajectory


@pytest.mark.slow
def test_resume_counts_only_trials_whose_latest_row_is_stale(tmp_path, capsys):
    path = tmp_path / "tri.pt"
    torch.manual_seed(0)
    save_policy(path, FormationPolicy(), {"task": "triangulation"})
    trials = [Trial("table2", "triangulation", str(path), 4, 77, 1.0)]
    out = tmp_path / "r"
    first = run_trials(trials, out, workers=1)
    old = dict(first[0], policy_sha256="0" * 64, final_error=-1.0)  # an earlier row, superseded
    lines = (out / "trials.jsonl").read_text().splitlines()
    (out / "trials.jsonl").write_text("\n".join([json.dumps(old)] + lines) + "\n")
    capsys.readouterr()
    stats = {}
    assert run_trials(trials, out, workers=1, resume=True, stats=stats) == first
    assert stats == {"ran": 0, "reused": 1} and "other weights" not in capsys.readouterr().out
    (out / "trials.jsonl").write_text("\n".join(lines + [json.dumps(old)]) + "\n")  # now latest
    run_trials(trials, out, workers=1, resume=True, stats=stats)
    assert stats == {"ran": 1, "reused": 0} and "1 finished trial(s)" in capsys.readouterr().out


def test_summary_says_around_which_robot_circles_formed(tmp_path):
    a = np.arange(6) * np.pi / 3
    hexagon = 2.0 * np.column_stack([np.cos(a), np.sin(a)])
    good = np.vstack([hexagon, [[0.0, 0.0]]])  # landmark (last) at the centre
    bad = np.vstack([[[0.0, 0.0]], hexagon[1:], [hexagon[0]]])  # robot 0 at the centre
    base = {"group": "shapes", "task": "circle", "controller": "circle", "num_robots": 7}
    rows = [
        {**base, "seed": 1, "group_error": 0.02, "final_positions": good.tolist()},
        {**base, "seed": 2, "group_error": 0.30, "final_positions": bad.tolist()},
    ]
    text = write_summary(rows, tmp_path, "test")
    assert "Circle, learned: the final ring is centred on the landmark in 1 of 2 starts" in text
    assert "(mean Ē_g/d* 2.00 %) and on a mobile robot in 1 (mean Ē_g/d* 30.00 %)" in text
    text = write_summary(rows[:1], tmp_path, "test")  # no ring off the landmark: no mean of nothing
    assert (
        "on the landmark in 1 of 1 starts (mean Ē_g/d* 2.00 %) and on a mobile robot in 0;" in text
    )
    assert "nan" not in text


def test_landmark_in_view_counts_the_steps_a_landmark_is_in_some_map():
    from bulletform.evaluation.rollout import run_trial

    res = run_trial("line", "expert", None, seed=51013, duration_s=3.0, record=True)
    rec = res["record"]
    lm = rec.landmark_mask
    seen = np.zeros(2)
    at_start = None
    for pos, head in zip(rec.positions[:-1], rec.headings[:-1], strict=True):  # before each action
        now = np.zeros(2, dtype=bool)
        for j, (lx, ly) in enumerate(pos[lm]):
            for (x, y), th in zip(pos[~lm], head[~lm], strict=True):
                bx = np.cos(th) * (lx - x) + np.sin(th) * (ly - y)
                by = -np.sin(th) * (lx - x) + np.cos(th) * (ly - y)
                now[j] |= bool(-5 <= bx < 5 and -5 <= by < 5)
        seen += now
        at_start = now if at_start is None else at_start
    np.testing.assert_allclose(res["landmark_in_view"], seen / (len(rec.positions) - 1), atol=1e-4)
    assert 0 < min(res["landmark_in_view"]) < 1  # this start has a landmark out of every map
    assert res["landmark_in_view_at_start"] == at_start.tolist() == [False, True]
    assert "landmark_in_view" not in run_trial("triangulation", "expert", 4, 1, 0.5)


def test_summary_counts_trials_per_physics(tmp_path):
    base = {"group": "shapes", "task": "line", "controller": "line", "num_robots": 7}
    rows = [
        {**base, "seed": 1, "group_error": 0.02, "physics": "120 Hz, 20 iterations, urdf a"},
        {**base, "seed": 2, "group_error": 0.02, "physics": "120 Hz, 20 iterations, urdf a"},
        {**base, "seed": 3, "group_error": 0.02},  # a row from before the field
    ]
    text = write_summary(rows, tmp_path, "test")
    assert (
        "Trials per physics (settings, URDFs' SHA-256): 120 Hz, 20 iterations, urdf a (2), "
        "not recorded (before commit a9d10bd, 2026-12-17) (1)."
    ) in text


def test_summary_counts_starts_that_lost_a_landmark(tmp_path):
    base = {"group": "shapes", "task": "line", "controller": "line", "num_robots": 7}
    rows = [
        {**base, "seed": 1, "group_error": 0.02, "landmark_in_view": [1.0, 0.9]},
        {**base, "seed": 2, "group_error": 0.04, "landmark_in_view": [0.6, 1.0]},
        {**base, "seed": 3, "group_error": 1.10, "landmark_in_view": [0.01, 1.0]},
        {**base, "seed": 4, "group_error": 0.50},  # a row from before the field: left out
    ]
    text = write_summary(rows, tmp_path, "test")
    assert (
        "Line, learned: a landmark was outside every mobile robot's map for more than 50 % of the "
        "steps in 1 of 3 starts (mean Ē_g/d* 110.00 %); the other 2 (mean Ē_g/d* 3.00 %)"
    ) in text
    assert "Line, expert" not in text and "nan" not in text
    assert "at t = 0" not in text  # no row has landmark_in_view_at_start
    ok = {"success_10": True}
    rows = [
        {**rows[0], **ok, "landmark_in_view_at_start": [True, True]},
        {**rows[1], **ok, "landmark_in_view_at_start": [True, False]},
        {**rows[2], "success_10": False, "landmark_in_view_at_start": [False, True]},
        rows[3],
    ]
    text = write_summary(rows, tmp_path, "test")
    assert (
        "Line, learned: some landmark was in no mobile robot's map at t = 0 in 2 of 3 starts "
        "(mean Ē_g/d* 57.00 %, success 10 % 1 / 2); in every landmark's view at t = 0: 1 of 3 "
        "starts (mean Ē_g/d* 2.00 %, success 10 % 1 / 1)"
    ) in text


class _StopPolicy:
    """A learned-controller stand-in: every robot stops; counts its calls."""

    task, env_kwargs = None, {}

    def __init__(self):
        self.calls = 0

    def act(self, obs):
        self.calls += 1
        return np.zeros((len(obs["occupancy"]), 2), dtype=np.float32)


def test_handover_trial_follows_the_expert_then_the_policy():
    from bulletform.evaluation.rollout import run_trial

    stop = _StopPolicy()
    held = run_trial("triangulation", stop, 4, seed=3, duration_s=3.0, handover_s=2.0)
    expert = run_trial("triangulation", "expert", 4, seed=3, duration_s=2.0)
    # until the hand-over it is the expert's run, step for step
    assert held["handover_positions"] == expert["final_positions"]
    assert held["handover_error"] == expert["final_error"]
    assert stop.calls == 20  # the last 1 s at 0.05 s per step
    # stopped wheels: the formation stays where the expert left it (a short coast at most)
    moved = np.abs(np.array(held["final_positions"]) - np.array(held["handover_positions"]))
    assert moved.max() < 0.05
    with pytest.raises(ValueError, match="learned controller"):
        run_trial("triangulation", "expert", 4, seed=3, duration_s=3.0, handover_s=1.0)
    with pytest.raises(ValueError, match="before the end"):
        run_trial("triangulation", stop, 4, seed=3, duration_s=3.0, handover_s=3.0)


def test_handover_cli_refuses_bad_input(capsys):
    assert main(["--controller", "expert", "--trials", "1", "--handover", "5"]) == 2
    assert "learned policy" in capsys.readouterr().err
    assert main(["--policy", "triangulation", "--trials", "1", "--handover", "-1"]) == 2
    assert main(["--config", "evaluate/default.toml", "--handover", "5"]) == 2
    assert "one-off" in capsys.readouterr().err


@pytest.mark.slow
def test_forward_deadband_stops_a_creeping_team(tmp_path, creeping_policy):
    """Closed loop: a network that creeps forward at 3 % of full speed moves the team 1.2 m/s x
    0.03 x 3 s ≈ 0.1 m; with a 5 % forward dead band it stays where it started."""
    from bulletform.evaluation.rollout import run_trial
    from bulletform.policy.checkpoint import load_policy

    path = tmp_path / "creep.pt"
    save_policy(path, creeping_policy(0.03), {"task": "triangulation"})
    moved = {}  # m, per robot
    for band in (0.0, 0.05):
        res = run_trial("triangulation", load_policy(path, forward_deadband=band), 4, 3, 3.0)
        d = np.array(res["final_positions"]) - np.array(res["start_positions"])
        moved[band] = np.linalg.norm(d, axis=1)
    assert np.all((moved[0.0] > 0.08) & (moved[0.0] < 0.13))
    assert moved[0.05].max() < 0.005
    # the one-off CLI applies an override, records it and keys the rows by it
    args = ["--policy", str(path), "--num-robots", "4", "--trials", "1", "--duration", "1"]
    assert (
        main([*args, "--forward-deadband", "0.05", "--workers", "1", "--out", str(tmp_path / "r")])
        == 0
    )
    row = json.loads((tmp_path / "r" / "trials.jsonl").read_text())
    assert row["forward_deadband"] == 0.05 and row["key"].endswith("|deadband0.05")
    assert np.allclose(row["final_positions"], row["start_positions"], atol=0.005)


def test_action_smoothing_low_passes_each_robot_command():
    """u_t = a u_(t-1) + (1 - a) pi_t per robot, by hand from the unfiltered network's outputs;
    the first step after reset, and a new team size, take pi_t as it is."""
    from bulletform.policy.checkpoint import load_policy

    rng = np.random.default_rng(0)

    def obs(n):
        gso = (rng.random((n, n)) < 0.5).astype(np.float32)
        gso = np.triu(gso, 1) + np.triu(gso, 1).T
        return {"occupancy": (rng.random((n, 100, 100)) < 0.02).astype(np.uint8), "gso": gso}

    raw, smooth = load_policy("triangulation"), load_policy("triangulation", action_smoothing=0.75)
    o1, o2, o3 = obs(5), obs(5), obs(4)
    p1, p2, p3 = raw.act(o1), raw.act(o2), raw.act(o3)
    assert not np.allclose(p1, p2, atol=1e-3)  # the check below can tell the filter from none
    assert np.allclose(smooth.act(o1), p1, atol=1e-6)
    assert np.allclose(smooth.act(o2), 0.75 * p1 + 0.25 * p2, atol=1e-6)
    assert np.allclose(smooth.act(o3), p3, atol=1e-6)  # another team: no old command to mix
    smooth.reset()
    assert np.allclose(smooth.act(o2), p2, atol=1e-6)
    for bad in (-0.1, 1.0, True, "0.5"):
        with pytest.raises(ValueError, match="action_smoothing"):
            load_policy("triangulation", action_smoothing=bad)


@pytest.mark.parametrize(
    "flag, good, bad, name",
    [
        ("--forward-deadband", "0.05", "-1", "forward_deadband"),
        ("--action-smoothing", "0.5", "1", "action_smoothing"),
    ],
)
def test_output_stage_cli_refuses_bad_input(capsys, flag, good, bad, name):
    """The policy's output stages: learned one-off runs only, values checked by the Policy's rule."""
    assert main(["--controller", "expert", "--trials", "1", flag, good]) == 2
    assert "learned policy" in capsys.readouterr().err
    assert main(["--policy", "triangulation", "--trials", "1", flag, bad]) == 2
    assert name in capsys.readouterr().err
    assert main(["--config", "evaluate/default.toml", flag, good]) == 2
    assert "one-off" in capsys.readouterr().err


def test_report_only_writes_a_partial_report_and_runs_nothing(tmp_path, capsys):
    from bulletform.evaluation.protocol import load_protocol

    cfg = tmp_path / "tiny.toml"
    cfg.write_text(
        "trials = 2\nduration_s = 2.0\nsizes = []\nexpert_sizes = [4]\n"
        "scalability_sizes = []\nshape_trials = 0\n"
    )
    trials = build_trials(load_protocol(cfg))
    assert len(trials) == 2
    out = tmp_path / "r"
    args = ["--config", str(cfg), "--out", str(out), "--report-only", "--no-figures"]
    assert main(args) == 2 and "no finished trials" in capsys.readouterr().err
    run_trials(trials[:1], out, workers=1)  # as if interrupted after one trial
    path = tmp_path / "tri.pt"
    save_policy(path, FormationPolicy(), {"task": "triangulation"})
    other = [Trial("table2", "triangulation", str(path), 4, 77, 0.5)]  # another protocol's row
    run_trials(other, out, workers=1, resume=True)
    capsys.readouterr()
    assert run_trials(trials[:1], out, workers=1, resume=True) and "other weights" not in (
        capsys.readouterr().out
    )  # that row is not this protocol's to rerun
    before = (out / "trials.jsonl").read_text()
    assert main(args) == 0
    assert (out / "trials.jsonl").read_text() == before  # nothing ran
    text = (out / "summary.md").read_text()
    assert "partial: 1 of 2 trials finished" in text
    run_trials(trials, out, workers=1, resume=True)  # the other one
    assert main(args) == 0 and "2 trials, all finished" in (out / "summary.md").read_text()
    assert main(["--report-only"]) == 2


def test_expert_one_off_picks_the_teacher(tmp_path, capsys):
    base = ["--controller", "expert", "--num-robots", "4", "--trials", "1", "--duration", "3"]
    rows = {}
    for teacher in ("paper", "lattice"):
        out = tmp_path / teacher
        assert main([*base, "--expert", teacher, "--workers", "1", "--out", str(out)]) == 0
        assert f"expert ({teacher})" in capsys.readouterr().out
        rows[teacher] = json.loads((out / "trials.jsonl").read_text())
    assert (
        rows["lattice"]["env_kwargs"] == {"expert": "lattice"}
        and "expert-lattice" in rows["lattice"]["key"]
    )
    assert "env_kwargs" not in rows["paper"] and "expert" not in rows["paper"]["key"].split("|")[-1]
    # the same start, driven by another law
    assert rows["paper"]["start_positions"] == rows["lattice"]["start_positions"]
    assert rows["paper"]["final_positions"] != rows["lattice"]["final_positions"]


def test_expert_flag_refused_where_it_means_nothing(capsys):
    assert main(["--policy", "triangulation", "--trials", "1", "--expert", "lattice"]) == 2
    assert main(["--controller", "expert", "--task", "line", "--expert", "lattice"]) == 2
    assert "triangulation expert run" in capsys.readouterr().err
    assert main(["--config", "evaluate/default.toml", "--expert", "lattice"]) == 2
    assert "--expert is for a one-off run" in capsys.readouterr().err


def test_every_controller_on_a_start_gets_its_own_record_file():
    from bulletform.evaluation.protocol import record_name

    base = {"group": "scale", "task": "triangulation", "num_robots": 20, "seed": 3000}
    rows = [
        {**base, "controller": "expert", "expert": "paper"},
        {**base, "controller": "expert", "expert": "lattice"},
        {**base, "controller": "modular"},
        {**base, "controller": "triangulation"},
        {**base, "controller": "triangulation-robust"},
        {**base, "controller": "runs/a/policy.pt"},
        {**base, "controller": "runs/b/policy.pt"},
    ]
    names = [record_name(r) for r in rows]
    assert len(set(names)) == len(names)
    # the names the committed reports already use are kept
    assert names[0] == "scale_triangulation_expert_N20_s3000.npz"
    assert names[3] == "scale_triangulation_learned_N20_s3000.npz"
    assert names[1] == "scale_triangulation_expert-lattice_N20_s3000.npz"
    assert all("/" not in n for n in names)


def test_scale_protocol_runs_every_controller_on_the_same_starts(tmp_path, capsys):
    cfg = tmp_path / "scale.toml"
    cfg.write_text(
        'kind = "scale"\ncontrollers = ["expert:paper", "expert:lattice"]\n'
        "[[blocks]]\nsizes = [3]\ntrials = 2\nduration_s = 3.0\n"
        "[[blocks]]\nsizes = [4]\ntrials = 1\nduration_s = 2.0\n"
    )
    out = tmp_path / "r"
    assert main(["--config", str(cfg), "--out", str(out), "--workers", "1"]) == 0
    rows = json.loads((out / "results.json").read_text())
    assert len(rows) == 2 * 2 + 1 * 2
    for n, seeds in ((3, [1300, 1301]), (4, [1400])):
        for teacher in ("paper", "lattice"):
            got = [r for r in rows if r["num_robots"] == n and r["expert"] == teacher]
            assert sorted(r["seed"] for r in got) == seeds
    summary = (out / "summary.md").read_text()
    assert "| N | expert (paper) | expert (lattice) |" in summary
    lattice3 = [r for r in rows if r["num_robots"] == 3 and r["expert"] == "lattice"]
    ok = 100 * np.mean([r["success_10"] for r in lattice3])
    med = 100 * np.median([r["group_error"] for r in lattice3])
    assert f"{ok:.0f} % (2), {med:.2f} %" in summary.splitlines()[-1 - 1]  # the N = 3 row
    assert (out / "scale.png").exists()


@pytest.mark.parametrize(
    "text, named",
    [
        ('kind = "scale"\ncontrollers = []\n[[blocks]]\nsizes = [3]\ntrials = 1\n', "controllers"),
        (
            'kind = "scale"\ncontrollers = ["expert:x"]\n[[blocks]]\nsizes = [3]\ntrials = 1\n',
            "expert:x",
        ),
        ('kind = "scale"\ncontrollers = ["expert"]\n', "blocks"),
        ('kind = "scale"\ncontrollers = ["expert"]\nsize = 3\n', "size"),
        (
            'kind = "scale"\ncontrollers = ["expert"]\n[[blocks]]\nsizes = [1]\ntrials = 1\n',
            "sizes",
        ),
        (
            'kind = "scale"\ncontrollers = ["expert"]\n[[blocks]]\nsizes = [3]\ntrials = 0\n',
            "trials",
        ),
        (
            'kind = "scale"\ncontrollers = ["expert"]\n[[blocks]]\nsizes = [3]\ntrials = 1\n'
            "[[blocks]]\nsizes = [3]\ntrials = 1\n",
            "two blocks",
        ),
        ('kind = "scales"\n', "kind"),
    ],
)
def test_scale_protocol_bad_input_is_named(tmp_path, capsys, text, named):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert main(["--config", str(cfg), "--out", str(tmp_path / "r")]) == 2
    assert named in capsys.readouterr().err


def test_committed_scale_protocol_builds():
    from bulletform.evaluation.protocol import load_protocol
    from bulletform.evaluation.scale import build_scale_trials

    trials = build_scale_trials(load_protocol("evaluate/scale.toml"))
    per = {(t.num_robots, t.controller, t.expert) for t in trials}
    assert len(per) == 11 * 4  # 11 sizes; 2 networks (mixed sizes, trained on 5), 2 teachers
    assert sum(t.num_robots == 50 for t in trials) == 5 * 4
    assert {t.controller for t in trials} == {"triangulation", "triangulation-paper", "expert"}
    assert [(t.num_robots, t.controller) for t in trials if t.animate] == [(20, "triangulation")]


@pytest.mark.parametrize("n", [5, 9, 20])
def test_the_hold_start_is_an_exact_triangulation(n):
    """The lattice start: by brute force, every Gabriel edge (no third robot strictly inside the
    circle on the edge as diameter) is d* = 2 m long, so E_g/d* = 0 at t = 0."""
    from bulletform.evaluation.rollout import run_trial
    from bulletform.lattice import lattice_patch

    p = lattice_patch(n, 2.0)
    assert np.allclose(p.mean(0), 0.0, atol=1e-9)
    lengths = []
    for i in range(n):
        for j in range(i + 1, n):
            mid, r = (p[i] + p[j]) / 2, np.linalg.norm(p[i] - p[j]) / 2
            others = [k for k in range(n) if k not in (i, j)]
            if all(np.linalg.norm(p[k] - mid) >= r - 1e-9 for k in others):
                lengths.append(2 * r)
    assert len(lengths) >= n - 1 and np.allclose(lengths, 2.0)
    res = run_trial("triangulation", "expert", n, seed=7, duration_s=0.1, start="lattice")
    np.testing.assert_allclose(res["start_positions"], p, atol=1.5e-3)  # mm rounding
    import gymnasium as gym

    env = gym.make("bulletform/Formation-v0", num_robots=n, observe=False)
    _, info = env.reset(seed=7, options={"positions": p})
    env.close()
    assert info["formation_error"] < 1e-3  # the world places bodies to about 0.1 mm
    with pytest.raises(ValueError, match="start"):
        run_trial("line", "expert", None, seed=7, duration_s=0.1, start="lattice")


def test_a_hold_block_builds_its_own_group_beside_the_same_sizes():
    from bulletform.evaluation.scale import build_scale_trials

    cfg = {
        "controllers": ["expert"],
        "blocks": [
            {"sizes": [5], "trials": 2, "duration_s": 60.0},
            {"sizes": [5, 9], "trials": 1, "duration_s": 30.0, "start": "lattice"},
        ],
    }
    trials = build_scale_trials(cfg)
    hold = [t for t in trials if t.group == "hold"]
    assert [(t.num_robots, t.seed, t.start) for t in hold] == [
        (5, 1500, "lattice"),
        (9, 1900, "lattice"),
    ]
    assert all(t.key.endswith("|start-lattice") for t in hold)
    assert len({t.key for t in trials}) == len(trials)
    with pytest.raises(ValueError, match="start must be 'lattice'"):
        build_scale_trials({**cfg, "blocks": [{"sizes": [5], "trials": 1, "start": "grid"}]})
