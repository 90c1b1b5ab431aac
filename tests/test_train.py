"""DAgger trainer smoke runs: resume is exact, bad configs and run dirs are refused."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bulletform.cli.train import main
from bulletform.learning.config import TrainConfig, load_config, make_config
from bulletform.learning.dagger import DaggerTrainer
from bulletform.policy.checkpoint import load_policy

SMOKE = "train/smoke.toml"


def train(cfg, run_dir, resume=False):
    """One training invocation of ``cfg`` in ``run_dir``, closed whatever happens."""
    t = DaggerTrainer(cfg, run_dir, resume=resume)
    try:
        t.train()
    finally:
        t.close()


def run(tmp, episodes, resume=False, sets=()):
    train(load_config(SMOKE, [f"episodes={episodes}", "threads=1", *sets]), tmp, resume)


@pytest.mark.slow
def test_smoke_run_writes_checkpoint_policy_and_tensorboard(tmp_path):
    assert main(["--config", SMOKE, "--run-dir", str(tmp_path / "r"), "--set", "threads=1"]) == 0
    r = tmp_path / "r"
    assert (r / "checkpoint.pt").exists() and (r / "policy.pt").exists()
    assert list(r.glob("events.out.tfevents.*"))
    summary = json.loads((r / "train_summary.json").read_text())
    assert summary["invocations"][0]["episodes"] == 4
    pol = load_policy(r / "policy.pt")
    assert pol.task == "triangulation"


@pytest.mark.slow
def test_a_killed_run_keeps_its_time_up_to_its_last_checkpoint(tmp_path, monkeypatch):
    class Killed(BaseException):  # as a SIGKILL: nothing after it runs
        pass

    real, saved = DaggerTrainer._save, []

    def save(self):
        real(self)
        saved.append(self.episode)
        if len(saved) == 2:
            raise Killed

    monkeypatch.setattr(DaggerTrainer, "_save", save)
    r = tmp_path / "r"
    args = ["--config", SMOKE, "--run-dir", str(r), "--set", "threads=1"]
    with pytest.raises(Killed):
        main(args)
    record = json.loads((r / "train_summary.json").read_text())
    (first,) = record["invocations"]
    # killed in the second checkpoint: the first one's episode and time are on record
    assert first["finished"] is False and first["episodes"] == 1 and first["wall_s"] > 0
    assert record["total_wall_s"] == first["wall_s"]
    monkeypatch.undo()
    assert main([*args, "--resume"]) == 0
    record = json.loads((r / "train_summary.json").read_text())
    kept, second = record["invocations"]
    assert kept == first and second["finished"] is True and second["episodes"] == 4
    assert record["total_wall_s"] == pytest.approx(first["wall_s"] + second["wall_s"])


@pytest.mark.slow
@pytest.mark.parametrize("bf16", ["true", "false"])  # false: the learner acts through FastPolicy
def test_resume_gives_identical_weights(tmp_path, bf16):
    # bf16 is emulated (several times slower) on CPUs without bf16 units: half the episodes
    # of 0.5 s and one update of 2 teams there, still one interruption between them
    sets = [f"bf16={bf16}"] + (
        ["batch_size=10", "max_episode_s=0.5", "updates_per_episode=1"] if bf16 == "true" else []
    )
    last = 2 if bf16 == "true" else 4
    run(tmp_path / "straight", last, sets=sets)
    run(tmp_path / "split", last // 2, sets=sets)
    run(tmp_path / "split", last, resume=True, sets=sets)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    assert a["dataset_count"] == b["dataset_count"]
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k


@pytest.mark.slow
def test_fp32_learner_acts_as_the_eager_network(tmp_path):
    from bulletform.policy.fast import FastPolicy

    t = DaggerTrainer(load_config(SMOKE, ["bf16=false", "threads=1"]), tmp_path / "r")
    try:
        torch.manual_seed(2)
        for p in t.model.parameters():  # not the zero-ish init: a network with real outputs
            p.data.normal_(0.0, 0.05)
        obs, _ = t.start(1)
        fast = FastPolicy(t.model)
        eager = t.collector._learner_actions(t.model, obs, None)
        assert np.abs(eager).max() > 0.05
        np.testing.assert_allclose(
            t.collector._learner_actions(t.model, obs, fast), eager, atol=1e-4
        )
    finally:
        t.close()


@pytest.mark.slow
def test_resume_drops_partial_episode_data(tmp_path):
    run(tmp_path / "r", 2)
    ckpt = torch.load(tmp_path / "r" / "checkpoint.pt", weights_only=True)
    with open(tmp_path / "r" / "dataset" / "maps.bin", "ab") as f:  # a killed episode's tail
        f.write(b"\x01" * 1250 * 5 * 3)
    cfg = load_config(SMOKE, ["episodes=2", "threads=1"])
    t = DaggerTrainer(cfg, tmp_path / "r", resume=True)
    try:
        assert t.data.count == ckpt["dataset_count"]
    finally:
        t.close()


def test_bad_configs_are_named():
    with pytest.raises(ValueError, match="bogus"):
        make_config({"bogus": 1})
    with pytest.raises(ValueError, match="beta_decay"):
        make_config({"beta_decay": 1.5})
    with pytest.raises(ValueError, match="batch_size"):
        make_config({"batch_size": 0})
    with pytest.raises(ValueError, match="episodes"):
        make_config({"episodes": "many"})
    with pytest.raises(ValueError, match="landmark_body"):
        make_config({"landmark_body": "tree"})
    with pytest.raises(ValueError, match="map_frame"):
        make_config({"map_frame": "north"})
    with pytest.raises(ValueError, match="eval_handover_s"):
        make_config({"eval_handover_s": 40.0, "eval_duration_s": 40.0})  # no time left to hold


@pytest.mark.slow
def test_warm_start_copies_the_init_policy_and_records_it(tmp_path):
    import hashlib

    from bulletform.policy import FormationPolicy
    from bulletform.policy.checkpoint import save_policy

    torch.manual_seed(123)
    init = FormationPolicy()
    save_policy(tmp_path / "init.pt", init, {"task": "circle"})
    sha = hashlib.sha256((tmp_path / "init.pt").read_bytes()).hexdigest()
    # no gradient steps: the run's policy must be the init policy itself, not seed-0 weights
    cfg = load_config(
        SMOKE,
        ["episodes=1", "threads=1", "updates_per_episode=0", "task=circle"]
        + ["landmark_body=beacon", f"init_policy={tmp_path / 'init.pt'}"],
    )
    train(cfg, tmp_path / "r")
    pol = load_policy(tmp_path / "r" / "policy.pt")
    for k, v in init.state_dict().items():
        assert torch.equal(pol.model.state_dict()[k], v), k
    assert pol.metadata["init_policy"] == {"source": str(tmp_path / "init.pt"), "sha256": sha}
    assert pol.env_kwargs == {"landmark_body": "beacon"}
    from bulletform.learning.ship import run_summary

    assert run_summary(tmp_path / "r")["init_policy"]["sha256"] == sha  # what shipping records
    with pytest.raises(FileNotFoundError, match="nowhere.pt"):
        DaggerTrainer(load_config(SMOKE, ["init_policy=nowhere.pt"]), tmp_path / "r2")
    assert not (tmp_path / "r2").exists()  # nothing written for a bad init


def test_run_dir_and_resume_refusals(tmp_path, capsys):
    assert main(["--config", SMOKE, "--run-dir", str(tmp_path / "none"), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    (corrupt / "checkpoint.pt").write_bytes(b"garbage")
    assert main(["--config", SMOKE, "--run-dir", str(corrupt), "--resume"]) == 2
    assert (corrupt / "checkpoint.pt").read_bytes() == b"garbage"  # nothing overwritten
    other = tmp_path / "other"
    other.mkdir()
    (other / "something").write_text("x")
    assert main(["--config", SMOKE, "--run-dir", str(other)]) == 2


@pytest.mark.slow
def test_stop_after_stops_at_that_episode_and_a_resume_ends_as_an_unbroken_run(tmp_path, capsys):
    """``--stop-after E`` ends the invocation (exit 0) once episode E is checkpointed, the
    config unchanged; a copy taken there and resumed ends as a run never stopped."""
    import shutil

    from smoke_training import assert_same_run

    args = ["--config", SMOKE, "--set", "episodes=3", "--set", "threads=1"]
    r = tmp_path / "r"
    assert main([*args, "--run-dir", str(r), "--stop-after", "2"]) == 0
    assert torch.load(r / "checkpoint.pt", weights_only=True)["episode"] == 2
    summary = json.loads((r / "train_summary.json").read_text())
    assert summary["invocations"][-1]["episodes"] == 2
    assert not summary["invocations"][-1]["interrupted"]
    before = (r / "train_summary.json").read_text()
    for bad in ("2", "3", "7"):  # not after the run's episode 2, or not before its last (3)
        assert main([*args, "--run-dir", str(r), "--resume", "--stop-after", bad]) == 2
        assert f"--stop-after {bad} must lie after" in capsys.readouterr().err
    assert (r / "train_summary.json").read_text() == before  # nothing written
    shutil.copytree(r, tmp_path / "branch")
    assert main([*args, "--run-dir", str(tmp_path / "branch"), "--resume"]) == 0
    run(tmp_path / "whole", 3)
    assert_same_run(tmp_path / "whole", tmp_path / "branch")


@pytest.mark.slow
def test_resume_accepts_runs_from_before_a_config_key_existed(tmp_path):
    run(tmp_path / "r", 1)
    path = tmp_path / "r" / "checkpoint.pt"
    ckpt = torch.load(path, weights_only=True)
    for key in ("landmark_body", "init_policy"):  # keys added to TrainConfig later
        del ckpt["train_config"][key]
    torch.save(ckpt, path)
    run(tmp_path / "r", 2, resume=True)  # missing keys count as their defaults
    assert torch.load(path, weights_only=True)["episode"] == 2
    ckpt = torch.load(path, weights_only=True)
    ckpt["train_config"]["landmark_body"] = "beacon"  # a real difference is still refused
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match="landmark_body"):
        run(tmp_path / "r", 3, resume=True)


def test_beta_start_scales_the_paper_schedule():
    cfg = make_config({"beta_start": 0.5, "beta_decay": 0.9, "beta_every": 10})
    assert cfg.beta(9) == 0.5 and cfg.beta(10) == pytest.approx(0.45)
    assert make_config({}).beta(49) == 1.0  # the paper: beta_0 = 1
    with pytest.raises(ValueError, match="beta_start"):
        make_config({"beta_start": -0.1})


def test_aggregate_dataset_indexes_the_union_in_order(tmp_path):
    import numpy as np

    from bulletform.learning.dataset import AggregateDataset, TeamDataset

    rng = np.random.default_rng(0)
    mask = np.array([False, False, True])
    records = []  # the union written out by hand: prior a (3 kept of 4), prior b (2), own (3)
    parts = []
    for name, n, keep in (("a", 4, 3), ("b", 2, 2), ("own", 3, 3)):
        d = TeamDataset(tmp_path / name, 3, mask)
        for _ in range(n):
            rec = (rng.random((3, 100, 100)) < 0.1, rng.random((3, 3)) < 0.5, rng.random((3, 2)))
            d.append(*rec)
            records.append(rec)
        d.flush()
        records = records[: len(records) - (n - keep)]
        parts.append((d, keep))
    priors = [
        (TeamDataset(tmp_path / k, 3, mask, readonly=True), n) for k, n in (("a", 3), ("b", 2))
    ]
    agg = AggregateDataset(priors, parts[2][0])
    assert agg.count == 8 and agg.prior_count == 5
    idx = np.array([7, 0, 3, 2, 5, 4])
    maps, gso, act = agg.get(idx)
    for row, i in enumerate(idx):
        m, s, a = records[i]
        assert np.array_equal(maps[row], m) and np.array_equal(gso[row], s)
        assert np.allclose(act[row], a.astype(np.float32))
    with pytest.raises(PermissionError):
        priors[0][0].append(*records[0])
    with pytest.raises(ValueError, match="expects 9"):
        AggregateDataset([(priors[0][0], 9)], parts[2][0])


@pytest.mark.slow
def test_prior_data_joins_the_updates_and_is_recorded(tmp_path, capsys):
    run(tmp_path / "first", 1)
    prior = tmp_path / "first" / "dataset"
    n_prior = torch.load(tmp_path / "first" / "checkpoint.pt", weights_only=True)["dataset_count"]
    sets = ["threads=1", f"prior_data={prior}"]
    bad = ["--config", SMOKE, "--set", f"prior_data={tmp_path / 'nowhere'}"]
    assert main(bad + ["--run-dir", str(tmp_path / "bad")]) == 2
    assert "nowhere" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    other_team = ["--set", "num_robots=4"]  # a 5-robot data set cannot join a 4-robot run
    assert (
        main(bad[:3] + [f"prior_data={prior}"] + other_team + ["--run-dir", str(tmp_path / "bad")])
        == 2
    )
    assert "another shape" in capsys.readouterr().err and not (tmp_path / "bad").exists()
    for name, eps in (("straight", [2]), ("split", [1, 2])):
        for k, e in enumerate(eps):
            if k > 0:  # the prior run grows between the invocations; D keeps its first cut
                run(tmp_path / "first", 2, resume=True)
            train(load_config(SMOKE, sets + [f"episodes={e}"]), tmp_path / name, resume=k > 0)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k
    grown = torch.load(tmp_path / "first" / "checkpoint.pt", weights_only=True)["dataset_count"]
    assert grown > n_prior
    recorded = json.loads((tmp_path / "split" / "prior_data.json").read_text())
    assert recorded == [{"path": str(prior), "records": n_prior}]
    hist = json.loads(b["history"])
    assert [h["prior_records"] for h in hist] == [n_prior, n_prior]
    assert load_policy(tmp_path / "split" / "policy.pt").metadata["prior_data"] == recorded
    # the union changes the mini-batches: same seed without prior data gives other weights
    run(tmp_path / "alone", 2)
    c = torch.load(tmp_path / "alone" / "checkpoint.pt", weights_only=True)
    assert any(not torch.equal(a["policy"][k], c["policy"][k]) for k in a["policy"])


@pytest.mark.slow
def test_ship_copies_one_run_and_averages_an_ensemble(tmp_path, monkeypatch, rng):
    import numpy as np

    from bulletform.cli import ship
    from bulletform.learning import ship as shipping
    from bulletform.policy.checkpoint import read_checkpoint

    runs = []
    for seed in (0, 1):
        runs.append(tmp_path / f"r{seed}")
        train(load_config(SMOKE, ["episodes=1", "threads=1", f"seed={seed}"]), runs[-1])
    monkeypatch.setattr(shipping, "WEIGHTS_DIR", tmp_path / "w")
    assert ship.main(["--run-dir", str(runs[0]), "--name", "triangulation"]) == 0
    single = tmp_path / "w" / "triangulation.pt"
    assert single.read_bytes() == (runs[0] / "policy.pt").read_bytes()
    first = json.loads((tmp_path / "w" / "triangulation.train.json").read_text())
    assert first["episodes_done"] == 1 and first["config"]["seed"] == 0
    kept = tmp_path / "seed0.pt"  # the shipped file, moved aside with its summary
    kept.write_bytes(single.read_bytes())
    (tmp_path / "seed0.train.json").write_text(json.dumps(first))
    argv = ["--member", str(kept), "--run-dir", str(runs[1]), "--name", "triangulation"]
    assert ship.main(argv) == 0
    summary = json.loads((tmp_path / "w" / "triangulation.train.json").read_text())
    assert [m["config"]["seed"] for m in summary["members"]] == [0, 1]
    ens = load_policy(single)
    assert ens.is_ensemble and ens.task == "triangulation"
    assert read_checkpoint(single)["metadata"]["sources"] == [str(kept), str(runs[1])]
    occ = (rng.random((5, 100, 100)) < 0.02).astype(np.uint8)
    gso = np.ones((5, 5), dtype=np.float32) - np.eye(5, dtype=np.float32)
    parts = [load_policy(r / "policy.pt").act({"occupancy": occ, "gso": gso}) for r in runs]
    np.testing.assert_allclose(
        ens.act({"occupancy": occ, "gso": gso}), np.mean(parts, 0), atol=1e-6
    )
    with pytest.raises(SystemExit, match="not 'line'"):
        ship.main(["--run-dir", str(runs[0]), "--name", "line"])
    with pytest.raises(ValueError, match="ensemble of 2 networks"):
        DaggerTrainer(load_config(SMOKE, [f"init_policy={single}"]), tmp_path / "r2")
    assert not (tmp_path / "r2").exists()
    # one --member alone ships that file as it is: here the seed-0 network back again
    assert ship.main(["--member", str(kept), "--name", "triangulation"]) == 0
    assert single.read_bytes() == kept.read_bytes()
    assert json.loads((tmp_path / "w" / "triangulation.train.json").read_text()) == first


def _hidden_by_hand(info) -> bool:
    """Some landmark's body-frame offset from every mobile robot lies outside [-5, 5) m."""
    import numpy as np

    pos, head, lm = info["positions"], info["headings"], info["landmark_mask"]
    for lx, ly in pos[lm]:
        seen = False
        for (x, y), th in zip(pos[~lm], head[~lm], strict=True):
            bx = np.cos(th) * (lx - x) + np.sin(th) * (ly - y)
            by = -np.sin(th) * (lx - x) + np.cos(th) * (ly - y)
            seen |= bool(-5 <= bx < 5 and -5 <= by < 5)
        if not seen:
            return True
    return False


@pytest.mark.slow
def test_skip_unobservable_keeps_only_snapshots_with_every_landmark_in_some_map(tmp_path):

    from bulletform.evaluation.rollout import make_env
    from bulletform.learning.collect import episode_seed

    # seed 5's first training start has the left landmark out of every map for part of 3 s
    sets = ["episodes=1", "threads=1", "task=line", "seed=5", "max_episode_s=3.0"]
    sets += ["updates_per_episode=1", "eval_trials=0"]
    counts = {}
    for skip in (False, True):
        t = DaggerTrainer(
            load_config(SMOKE, sets + [f"skip_unobservable={skip}"]), tmp_path / str(skip)
        )
        try:
            t.train()
            counts[skip] = (t.data.count, t.history[-1]["skipped"])
        finally:
            t.close()
    # independent count: the expert drives episode 1 (beta = 1); a landmark is in view when its
    # body-frame offset from some mobile robot lies in [-5, 5) m on both axes
    env = make_env("line", observe=False)
    _, info = env.reset(seed=episode_seed(5, 1))
    in_view = 0
    for _ in range(60):
        in_view += not _hidden_by_hand(info)
        _, _, _, _, info = env.step(info["expert_action"])
    env.close()
    assert 0 < in_view < 60
    assert counts[False] == (60, 0)
    assert counts[True] == (in_view, 60 - in_view)


@pytest.mark.slow
def test_hidden_start_share_redraws_starts_until_a_landmark_is_out_of_every_map(tmp_path):
    from bulletform.evaluation.rollout import make_env
    from bulletform.learning.collect import episode_seed

    sets = ["threads=1", "task=line", "seed=3", "eval_trials=0"]
    plain = DaggerTrainer(load_config(SMOKE, sets), tmp_path / "plain")
    every = DaggerTrainer(load_config(SMOKE, sets + ["hidden_start_share=1"]), tmp_path / "all")
    half = DaggerTrainer(load_config(SMOKE, sets + ["hidden_start_share=0.5"]), tmp_path / "half")
    env = make_env("line", observe=False)
    try:
        redrawn = 0
        for e in range(1, 13):
            _, ref = env.reset(seed=episode_seed(3, e))
            _, p = plain.start(e)
            assert (p["positions"] == ref["positions"]).all()  # share 0: the paper's start
            _, a = every.start(e)
            assert _hidden_by_hand(a)
            _, h = half.start(e)
            assert _hidden_by_hand(h) or (h["positions"] == ref["positions"]).all()
            redrawn += not (h["positions"] == ref["positions"]).all()
            # the same episode gets the same start again (resume)
            assert (every.start(e)[1]["positions"] == a["positions"]).all()
        assert sum(_hidden_by_hand(plain.start(e)[1]) for e in range(1, 13)) < 12
        assert 0 < redrawn < 12
    finally:
        for t in (plain, every, half):
            t.close()
        env.close()


def _blind_by_hand(info) -> bool:
    """Some mobile robot has every other robot outside its 10 m x 10 m egocentric square."""
    pos, head, lm = info["positions"], info["headings"], info["landmark_mask"]
    for i in np.flatnonzero(~lm):
        c, s = np.cos(head[i]), np.sin(head[i])
        d = pos - pos[i]
        body = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
        inside = np.all((body >= -5.0) & (body < 5.0), axis=1)
        inside[i] = False
        if not inside.any():
            return True
    return False


def test_a_team_that_never_draws_a_blind_start_trains_on_its_own_start(tmp_path):
    """Twenty robots in their start square leave nobody's map empty: the episode keeps its own
    start (the plain reset of its seed), says so, and the run goes on."""
    from bulletform.evaluation.rollout import make_env
    from bulletform.learning.collect import episode_seed

    sets = ["threads=1", "seed=3", "eval_trials=0", "num_robots=20", "blind_start_share=1"]
    trainer = DaggerTrainer(load_config(SMOKE, sets), tmp_path)
    env = make_env("triangulation", num_robots=20, observe=False)
    try:
        with pytest.warns(RuntimeWarning, match="no start with a blind robot"):
            _, info = trainer.start(1)
        plain = env.reset(seed=episode_seed(3, 1))[1]
        np.testing.assert_array_equal(info["positions"], plain["positions"])
        assert not _blind_by_hand(info)
    finally:
        trainer.close()
        env.close()


@pytest.mark.slow
def test_blind_start_share_redraws_starts_until_some_robot_sees_no_other(tmp_path):
    from bulletform.evaluation.rollout import make_env
    from bulletform.learning.collect import episode_seed

    sets = ["threads=1", "task=line", "seed=3", "eval_trials=0"]
    every = DaggerTrainer(load_config(SMOKE, sets + ["blind_start_share=1"]), tmp_path / "all")
    both = DaggerTrainer(
        load_config(SMOKE, sets + ["hidden_start_share=0.5", "blind_start_share=0.5"]),
        tmp_path / "both",
    )
    env = make_env("line", observe=False)
    try:
        plain = [env.reset(seed=episode_seed(3, e))[1] for e in range(1, 6)]
        assert sum(_blind_by_hand(p) for p in plain) < 3  # about 4 % of the paper's starts
        kinds = set()
        for e in range(1, 6):
            _, a = every.start(e)
            same = (a["positions"] == plain[e - 1]["positions"]).all()
            assert _blind_by_hand(a) and (not same or _blind_by_hand(plain[e - 1]))
            assert (every.start(e)[1]["positions"] == a["positions"]).all()  # resume
            _, b = both.start(e)  # one coin: a hidden-landmark start or a blind one
            hidden, blind = _hidden_by_hand(b), _blind_by_hand(b)
            assert hidden or blind
            kinds.add((hidden, blind))
        assert len(kinds) > 1
        # the start taken is the first blind one of the episode's fixed sequence of seeds, found
        # here by building every start of it (the search skips most without building them)
        seed = episode_seed(3, 1)
        for k in range(200):
            _, info = env.reset(seed=(seed + k * 7_919_111) % (2**31))
            if _blind_by_hand(info):
                break
        np.testing.assert_array_equal(every.start(1)[1]["positions"], info["positions"])
    finally:
        for t in (every, both):
            t.close()
        env.close()


@pytest.mark.slow
def test_a_stage_may_turn_blind_starts_on_for_triangulation(tmp_path):
    """``blind_start_share`` is a stage key: from the stage's first episode every start leaves
    some robot's map without another robot (checked by hand), before it the paper's start."""
    from bulletform.evaluation.rollout import make_env
    from bulletform.learning.collect import episode_seed

    base = load_config(SMOKE, ["threads=1", "seed=4", "eval_trials=0", "episodes=4"])
    default = TrainConfig().to_dict()
    values = {k: v for k, v in base.to_dict().items() if v != default[k]}
    cfg = make_config({**values, "stages": [{"start": 3, "blind_start_share": 1.0}]})
    t = DaggerTrainer(cfg, tmp_path / "r")
    env = make_env("triangulation", observe=False)
    try:
        for e in (1, 2):
            plain = env.reset(seed=episode_seed(4, e))[1]["positions"]
            np.testing.assert_array_equal(t.start(e)[1]["positions"], plain)
        assert all(_blind_by_hand(t.start(e)[1]) for e in (3, 4))
    finally:
        t.close()
        env.close()


@pytest.mark.parametrize("bad", ["blind_start_share=-0.1", "blind_start_share=0.6"])
def test_blind_start_share_out_of_range_is_refused(bad):
    with pytest.raises(ValueError, match="blind_start_share"):
        load_config(SMOKE, ["task=line", "hidden_start_share=0.5", bad])


@pytest.mark.parametrize("bad", ["hidden_start_share=1.5", "hidden_start_share=-0.1"])
def test_hidden_start_share_out_of_range_is_refused(bad):
    with pytest.raises(ValueError, match="hidden_start_share"):
        load_config(SMOKE, ["task=line", bad])


def test_hidden_start_share_needs_a_landmark_task():
    with pytest.raises(ValueError, match="hidden_start_share"):
        load_config(SMOKE, ["hidden_start_share=0.5"])


@pytest.mark.parametrize(
    "path",
    sorted(
        str(p)
        for pattern in ("train/*.toml", "evaluate/*.toml", "experiments/*/*.toml")
        for p in __import__("pathlib").Path().glob(pattern)
    ),
)
def test_every_committed_config_loads(path):
    """Every train recipe and evaluation protocol in the repository resolves and validates (an
    unknown key, a wrong type or an impossible value raises)."""
    from bulletform.evaluation.protocol import build_trials, load_protocol
    from bulletform.evaluation.robustness import build_robustness_trials
    from bulletform.evaluation.scale import build_scale_trials
    from bulletform.recipes import read_recipe

    values = read_recipe(path)
    if (
        path.startswith("train/")
        or "controllers" not in values
        and "kind" not in values
        and "trials" not in values
    ):
        load_config(path)
        return
    protocol = load_protocol(path)
    build = {"scale": build_scale_trials, "robustness": build_robustness_trials}.get(
        protocol.get("kind", "paper"), build_trials
    )
    assert build(protocol)


@pytest.mark.slow
def test_gnn_hops_trains_a_k_hop_policy_that_hears_two_hops_away(tmp_path):
    import numpy as np

    with pytest.raises(ValueError, match="gnn_hops"):
        make_config({"gnn_hops": -1})
    train(
        load_config(SMOKE, ["episodes=1", "threads=1", "gnn_hops=2", "eval_every=0"]),
        tmp_path / "k2",
    )
    pol = load_policy(tmp_path / "k2" / "policy.pt")
    assert pol.model.config.hops == 2
    # a chain 0 - 1 - 2 - 3 - 4: robot 2 hears robot 0's map through robot 1 with k = 2 only
    chain = np.zeros((5, 5), dtype=np.float32)
    for i in range(4):
        chain[i, i + 1] = chain[i + 1, i] = 1.0
    rng = np.random.default_rng(3)
    occ = (rng.random((5, 100, 100)) < 0.02).astype(np.uint8)
    other = occ.copy()
    other[0] = (rng.random((100, 100)) < 0.05).astype(np.uint8)
    a = pol.act({"occupancy": occ, "gso": chain})
    b = pol.act({"occupancy": other, "gso": chain})
    assert np.abs(a[2] - b[2]).max() > 1e-6 and np.abs(a[3:] - b[3:]).max() == 0
    # a one-hop warm start into a two-hop run is refused before anything is written
    with pytest.raises(ValueError, match="architecture"):
        DaggerTrainer(
            load_config(SMOKE, ["gnn_hops=2", "init_policy=triangulation"]), tmp_path / "x"
        )
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_gnn_aggregation_mean_trains_a_policy_that_averages_its_neighbours(tmp_path):
    import numpy as np

    with pytest.raises(ValueError, match="gnn_aggregation"):
        make_config({"gnn_aggregation": "max"})
    train(
        load_config(SMOKE, ["episodes=1", "threads=1", "gnn_aggregation=mean", "eval_every=0"]),
        tmp_path / "mean",
    )
    pol = load_policy(tmp_path / "mean" / "policy.pt")
    assert pol.model.config.aggregation == "mean"
    # robot 0 with neighbours 1, 2 hears the same as with neighbours 1, 2, 3, 4 when 3, 4 see
    # what 1, 2 see (the mean is unchanged; a sum would double)
    rng = np.random.default_rng(5)
    occ = (rng.random((5, 100, 100)) < 0.02).astype(np.uint8)
    occ[3], occ[4] = occ[1], occ[2]
    two = np.zeros((5, 5), dtype=np.float32)
    two[0, 1:3] = two[1:3, 0] = 1.0
    four = np.zeros((5, 5), dtype=np.float32)
    four[0, 1:] = four[1:, 0] = 1.0
    a = pol.act({"occupancy": occ, "gso": two})[0]
    b = pol.act({"occupancy": occ, "gso": four})[0]
    np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.slow
def test_in_training_hold_evaluation_matches_a_direct_hold_trial(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from bulletform.evaluation.rollout import run_trial

    sets = ["episodes=1", "threads=1", "eval_trials=1", "eval_duration_s=2.0"]
    train(load_config(SMOKE, sets + ["eval_handover_s=1.0"]), tmp_path / "r")
    ckpt = torch.load(tmp_path / "r" / "checkpoint.pt", weights_only=True)
    ev = json.loads(ckpt["history"])[-1]["eval"]
    # the hold test of the saved policy, run here by hand on the evaluation's first start
    held = run_trial(
        "triangulation",
        load_policy(tmp_path / "r" / "policy.pt", fast=True),  # the path evaluation runs
        5,
        10_000_000,
        2.0,
        handover_s=1.0,
    )
    assert ev["5"]["hold_formation_error"] == pytest.approx(held["group_error"], rel=1e-6)
    assert ev["5"]["hold_success_10"] == float(held["success_10"])
    assert ev["5"]["hold_formation_error"] != ev["5"]["formation_error"]  # a different trial
    assert "formation_error" in ev["7"] and "hold_formation_error" in ev["7"]
    acc = EventAccumulator(str(tmp_path / "r")).Reload()
    assert {"eval/hold_formation_error_N5", "eval/formation_error_N5"} <= set(acc.Tags()["scalars"])


@pytest.mark.slow
def test_mirror_augment_reflects_maps_and_swaps_wheels_as_a_reflected_world_does(tmp_path):
    """``mirrored`` by hand (one cell, one action), and against the environment: a 7-robot scene
    and its reflection (y -> -y, heading -> -heading) give maps and expert labels that the
    mirrored snapshot matches, to the physics-rounding tolerance of ``test_env``."""
    import gymnasium as gym

    from bulletform.learning.dagger import mirrored

    maps = np.zeros((2, 3, 100, 100), np.uint8)
    maps[:, 1, 40, 10] = 1
    act = np.arange(12, dtype=np.float32).reshape(2, 3, 2)
    m, a = mirrored(maps, act, np.array([False, True]))
    assert m[1, 1, 40, 89] == 1 and m[1].sum() == 1 and np.array_equal(m[0], maps[0])
    assert np.array_equal(a[1], act[1][:, ::-1]) and np.array_equal(a[0], act[0])
    assert maps[1, 1, 40, 10] == 1 and act[1, 0, 0] == 6.0  # inputs untouched

    envs = [
        gym.make("bulletform/Formation-v0", num_robots=7, lidar={"noise_std_m": 0.0}).unwrapped
        for _ in range(2)
    ]
    try:
        _, info = envs[0].reset(seed=5)
        pos, head = info["positions"], info["headings"]
        o1, i1 = envs[0].reset(options={"positions": pos, "headings": head})
        o2, i2 = envs[1].reset(options={"positions": pos * [1.0, -1.0], "headings": -head})
    finally:
        for e in envs:
            e.close()
    m, a = mirrored(o1["occupancy"][None], i1["expert_action"][None], np.array([True]))
    assert o1["occupancy"].sum() > 100
    assert (m[0] != o2["occupancy"]).sum() <= 0.02 * o1["occupancy"].sum()
    np.testing.assert_allclose(a[0], i2["expert_action"], atol=1e-3)
    assert np.abs(a[0] - i1["expert_action"]).max() > 0.05  # the swap mattered


@pytest.mark.slow
def test_mirror_augment_trains_and_resumes_identically(tmp_path):
    sets = ["mirror_augment=true"]
    run(tmp_path / "a", 4, sets=sets)
    run(tmp_path / "b", 2, sets=sets)
    run(tmp_path / "b", 4, resume=True, sets=sets)
    run(tmp_path / "c", 4)
    w = [load_policy(tmp_path / r / "policy.pt").model.state_dict() for r in "abc"]
    assert all(torch.equal(w[0][k], w[1][k]) for k in w[0])
    assert not all(torch.equal(w[0][k], w[2][k]) for k in w[0])  # the mirroring took part


def test_bf16_on_a_cpu_without_bf16_units_warns():
    from bulletform.cli.train import precision_warning
    from bulletform.machine import bf16_in_flags

    # /proc/cpuinfo flag lists: an AVX2-only Zen 3, and a Sapphire Rapids with AMX
    assert not bf16_in_flags("fpu sse2 avx avx2 fma".split())
    assert bf16_in_flags("avx2 avx512f avx512_bf16 amx_tile".split())
    assert bf16_in_flags("avx2 amx_bf16 amx_tile".split())
    on, off = make_config({"bf16": True}), make_config({"bf16": False})
    assert "bf16=false" in precision_warning(on, False)
    assert precision_warning(on, True) is None
    assert precision_warning(on, None) is None  # flags unreadable: say nothing
    assert precision_warning(off, False) is None
    # this machine's answer agrees with its own flags, read here independently
    info = Path("/proc/cpuinfo")
    if info.exists():
        from bulletform.machine import cpu_has_bf16

        flags = next((ln for ln in info.read_text().splitlines() if ln.startswith("flags")), None)
        if flags is not None:
            want = any(f in flags.split(":", 1)[1].split() for f in ("avx512_bf16", "amx_bf16"))
            assert cpu_has_bf16() is want


@pytest.mark.slow
def test_map_frame_reaches_the_env_and_the_policy_metadata(tmp_path):
    """``map_frame = "world"`` trains on world-aligned maps and the saved policy asks for them;
    the default writes nothing, so earlier policies' ``env_kwargs`` still agree (ensembles)."""
    t = DaggerTrainer(load_config(SMOKE, ["map_frame=world", "task=line"]), tmp_path / "w")
    try:
        assert t.env.unwrapped.map_frame == "world"
        assert t.env_kwargs == {"landmark_body": "robot", "map_frame": "world"}
    finally:
        t.close()
    t = DaggerTrainer(load_config(SMOKE, []), tmp_path / "b")
    try:
        assert t.env.unwrapped.map_frame == "body"
        assert t.env_kwargs == {"landmark_body": "robot"}
    finally:
        t.close()


@pytest.mark.slow
def test_keep_every_keeps_the_policy_of_those_episodes(tmp_path):
    from bulletform.learning.dagger import kept_policy

    run(tmp_path / "kept", 4, sets=["keep_every=2"])
    run(tmp_path / "two", 2)  # a separate run stopped after episode 2
    kept = sorted(p.name for p in (tmp_path / "kept" / "policies").iterdir())
    assert kept == ["ep0002.pt", "ep0004.pt"]
    ep2 = load_policy(kept_policy(tmp_path / "kept", 2))
    assert ep2.metadata["episodes"] == 2
    for a, b in (
        (ep2, load_policy(tmp_path / "two" / "policy.pt")),
        (
            load_policy(kept_policy(tmp_path / "kept", 4)),
            load_policy(tmp_path / "kept" / "policy.pt"),
        ),
    ):
        sa, sb = a.model.state_dict(), b.model.state_dict()
        assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_average_kept_ends_the_run_with_the_mean_of_its_last_kept_networks(tmp_path):
    from bulletform.learning.dagger import kept_policy

    run(tmp_path / "r", 4, sets=["keep_every=1", "average_kept=3"])
    read = lambda p: torch.load(p, weights_only=True)  # noqa: E731
    kept = [read(kept_policy(tmp_path / "r", e))["state_dict"] for e in (2, 3, 4)]
    final = read(tmp_path / "r" / "policy.pt")
    last = read(tmp_path / "r" / "checkpoint.pt")["policy"]
    for key, value in final["state_dict"].items():
        if value.is_floating_point():  # by hand: (a + b + c) / 3
            expect = (kept[0][key] + kept[1][key] + kept[2][key]) / 3
            torch.testing.assert_close(value, expect, rtol=0, atol=1e-6)
        else:  # BatchNorm's num_batches_tracked
            assert value == max(k[key] for k in kept)
        torch.testing.assert_close(last[key], kept[2][key], rtol=0, atol=0)  # resume goes on
    assert not all(torch.equal(final["state_dict"][k], last[k]) for k in last)
    paths = [a["path"] for a in final["metadata"]["weight_average_of"]]
    assert paths == ["policies/ep0002.pt", "policies/ep0003.pt", "policies/ep0004.pt"]
    # a finished run taken on with the key (it changes no episode) gets the same average
    run(tmp_path / "plain", 4, sets=["keep_every=1"])
    run(tmp_path / "plain", 4, resume=True, sets=["keep_every=1", "average_kept=3"])
    again = read(tmp_path / "plain" / "policy.pt")["state_dict"]
    assert all(torch.equal(again[k], final["state_dict"][k]) for k in again)
    assert read(tmp_path / "plain" / "checkpoint.pt")["train_config"]["average_kept"] == 3


def test_batchnorm_batches_redo_the_means_statistics_and_keep_its_weights(tmp_path):
    from bulletform.learning.dagger import kept_policy

    keys = ["keep_every=1", "average_kept=3"]
    run(tmp_path / "r", 4, sets=[*keys, "batchnorm_batches=5"])
    read = lambda p: torch.load(p, weights_only=True)  # noqa: E731
    kept = [read(kept_policy(tmp_path / "r", e))["state_dict"] for e in (2, 3, 4)]
    final = read(tmp_path / "r" / "policy.pt")
    stats = ("running_mean", "running_var", "num_batches_tracked")
    for key, value in final["state_dict"].items():
        if key.endswith("num_batches_tracked"):
            assert int(value) == 5  # counted afresh over the five batches
        elif key.endswith(stats):
            assert not torch.allclose(value, (kept[0][key] + kept[1][key] + kept[2][key]) / 3)
        else:  # the weights: the mean, by hand
            expect = (kept[0][key] + kept[1][key] + kept[2][key]) / 3
            torch.testing.assert_close(value, expect, rtol=0, atol=1e-6)
    assert final["metadata"]["batchnorm_recomputed_from_batches"] == 5
    # a finished run taken on with the keys draws the same batches and writes the same network
    run(tmp_path / "plain", 4, sets=["keep_every=1"])
    run(tmp_path / "plain", 4, resume=True, sets=[*keys, "batchnorm_batches=5"])
    again = read(tmp_path / "plain" / "policy.pt")["state_dict"]
    assert all(torch.equal(again[k], final["state_dict"][k]) for k in again)


@pytest.mark.parametrize("sets", [["batchnorm_batches=4"], ["batchnorm_batches=-1"]])
def test_batchnorm_batches_need_a_weight_average(sets):
    with pytest.raises(ValueError, match="batchnorm_batches"):
        load_config(SMOKE, sets)


@pytest.mark.parametrize(
    "sets",
    [["average_kept=1", "keep_every=1"], ["average_kept=2"], ["average_kept=3", "keep_every=2"]],
)
def test_average_kept_needs_enough_kept_networks_ending_at_the_last_episode(sets):
    with pytest.raises(ValueError, match="average_kept"):
        load_config(SMOKE, sets)


def test_expert_key_picks_the_teacher_and_is_recorded_only_when_not_the_papers():
    from bulletform.experts import LatticeExpert, TriangulationExpert
    from bulletform.learning.collect import Collector, env_kwargs_of

    paper = load_config(SMOKE, [])
    assert paper.expert == "paper" and "expert" not in env_kwargs_of(paper)
    lattice = load_config(SMOKE, ["expert=lattice"])
    assert env_kwargs_of(lattice)["expert"] == "lattice"
    for cfg, kind in ((paper, TriangulationExpert), (lattice, LatticeExpert)):
        c = Collector(cfg)  # the env default is the lattice: "paper" must be passed through
        try:
            assert type(c.env.expert) is kind
        finally:
            c.env.close()
    with pytest.raises(ValueError, match="expert"):
        load_config(SMOKE, ["expert=lattice", "task=line"])
    with pytest.raises(ValueError, match="expert"):
        load_config(SMOKE, ["expert=eq7"])


def test_a_value_outside_a_keys_choices_lists_them():
    with pytest.raises(ValueError, match=r"gnn_aggregation='sum' \(one of add, mean\)"):
        load_config(SMOKE, ["gnn_aggregation=sum"])
    with pytest.raises(ValueError, match=r"expert='oracle' \(one of lattice, paper, switched\)"):
        make_config({"expert": "oracle"})


def test_train_help_shows_each_keys_default_and_runnable_examples(capsys):
    from bulletform.cli.train import build_parser

    text = build_parser().format_help()
    assert "[default: 0.0001]" in text and "[default: 'add']" in text
    for line in text.splitlines():
        if "--config train/" in line:
            path = line.split("--config ")[1].split()[0]
            assert Path(path).is_file(), line


def test_team_sizes_take_a_list_or_a_range_and_bad_ones_are_named():
    assert make_config({"team_sizes": [4, 5, 12]}).team_sizes == (4, 5, 12)
    assert make_config({"team_sizes": "4-7"}).team_sizes == (4, 5, 6, 7)
    assert make_config({"team_sizes": "4,9"}).team_sizes == (4, 9)
    assert load_config(SMOKE, ["team_sizes=[4, 6]"]).team_sizes == (4, 6)
    assert load_config(SMOKE, ["team_sizes=4 6 8"]).team_sizes == (4, 6, 8)  # not [468]
    assert make_config({}).team_sizes == () and make_config({}).to_dict()["team_sizes"] == []
    for bad in ([], "", [1, 5], [4, 256], "9-4", "four", [4.5], [True, 5]):
        with pytest.raises(ValueError, match="team_sizes"):
            make_config({"team_sizes": bad})
    with pytest.raises(ValueError, match="team_sizes"):
        make_config({"task": "line", "team_sizes": [5, 7]})
    with pytest.raises(ValueError, match="prior_data"):
        make_config({"team_sizes": [4, 5], "prior_data": "runs/x/dataset"})
    assert load_config(SMOKE, ["team_sizes=[4, 6]", "batch_by_team_size=true"]).batch_by_team_size
    with pytest.raises(ValueError, match="batch_by_team_size"):
        make_config({"batch_by_team_size": True})  # one size only: nothing to balance


def test_one_size_batches_reach_the_learner(tmp_path, rng):
    cfg = load_config(SMOKE, ["team_sizes=[4, 7]", "batch_by_team_size=true", "threads=1"])
    t = DaggerTrainer(cfg, tmp_path / "r")
    try:
        for n in [4] * 30 + [7] * 2:  # many small-team records, few large ones
            gso = (1 - np.eye(n)).astype(np.float32)
            maps = (rng.random((n, 100, 100)) < 0.02).astype(np.uint8)
            t.data.append(maps, gso, rng.uniform(-1, 1, (n, 2)).astype(np.float32))
        t.data.flush()
        records_of = t.D.records_of()
        sizes = []
        for _ in range(200):
            records, masks = t._draw_batch(rng, records_of)
            assert len({len(r[0]) for r in records}) == 1  # one team size per batch
            sizes.append(len(records[0][0]))
        assert 70 < sizes.count(7) < 130  # half the batches, though 2 of 32 records
        assert np.isfinite(t.update(rng))
    finally:
        t.close()


def test_episode_team_sizes_are_drawn_per_episode_from_the_list():
    cfg = make_config({"team_sizes": [4, 8, 8, 12], "seed": 3})
    drawn = [cfg.episode_num_robots(e) for e in range(1, 401)]
    assert drawn == [cfg.episode_num_robots(e) for e in range(1, 401)]  # a function of (seed, e)
    counts = {n: drawn.count(n) for n in (4, 8, 12)}
    assert set(drawn) == {4, 8, 12} and 160 < counts[8] < 240  # repeats weight a size (1/2)
    assert 60 < counts[4] < 140 and 60 < counts[12] < 140
    assert make_config({"num_robots": 6}).episode_num_robots(17) == 6


@pytest.mark.slow
def test_mixed_team_sizes_store_each_episodes_size_and_resume_identically(tmp_path):
    sets = ["team_sizes=[4, 7]", "bf16=false"]
    run(tmp_path / "straight", 4, sets=sets)
    run(tmp_path / "split", 2, sets=sets)
    run(tmp_path / "split", 4, resume=True, sets=sets)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k
    history = json.loads(a["history"])
    cfg = load_config(SMOKE, sets)
    assert [h["num_robots"] for h in history] == [cfg.episode_num_robots(e) for e in range(1, 5)]
    assert {h["num_robots"] for h in history} == {4, 7}  # this seed draws both sizes
    order = np.fromfile(tmp_path / "straight" / "dataset" / "sizes.bin", np.uint8)
    expected = np.concatenate([[h["num_robots"]] * h["samples"] for h in history])
    assert np.array_equal(order, expected) and a["dataset_count"] == len(order)
    pol = load_policy(tmp_path / "straight" / "policy.pt")
    assert pol.metadata["trained_num_robots"] == [4, 7]


def test_impairment_ranges_are_drawn_per_episode_and_bad_ones_named():
    cfg = make_config(
        {
            "bf16": False,
            "impairments": {"lidar_noise_std_m": [0.0, 0.2], "map_latency_steps": [0, 3],
                            "packet_loss": 0.1},
        }
    )  # fmt: skip
    drawn = [cfg.episode_impairments(e) for e in range(1, 201)]
    assert drawn == [cfg.episode_impairments(e) for e in range(1, 201)]
    sig = np.array([d["lidar_noise_std_m"] for d in drawn])
    assert 0 <= sig.min() < 0.02 and 0.18 < sig.max() <= 0.2
    assert {d["map_latency_steps"] for d in drawn} == {0, 1, 2, 3}
    assert all(d["packet_loss"] == 0.1 for d in drawn)
    assert load_config(SMOKE, ['impairments={"ray_dropout": [0, 0.3]}']).impairments == {
        "ray_dropout": [0, 0.3]
    }
    for bad, match in (
        ({"lidar_noise_std_m": [0.2, 0.1]}, "backwards"),
        ({"ray_dropout": [0.0, 1.0]}, "ray_dropout"),
        ({"packet_loss": [0.1, 0.6], "packet_loss_burst_steps": [1, 5]}, "bursts"),
        ({"stops": [1, 2]}, "takes no range"),
        ({"sigma": 0.1}, "unknown impairment"),
        ("[1, 2]", "impairments"),
    ):
        with pytest.raises(ValueError, match=match):
            make_config({"bf16": False, "impairments": bad})
    with pytest.raises(ValueError, match="bf16 = false"):
        make_config({"bf16": True, "impairments": {"packet_loss": [0.0, 0.3]}})


def test_impairments_per_episode_draws_that_many_ranged_fields_and_keeps_the_fixed_ones():
    ranges = {"lidar_noise_std_m": [0.0, 0.2], "ray_dropout": [0.0, 0.5],
              "map_latency_steps": [0, 3], "wheel_noise_std_mps": 0.01}  # fmt: skip
    cfg = make_config({"impairments": ranges, "impairments_per_episode": 1})
    drawn = [cfg.episode_impairments(e) for e in range(1, 301)]
    assert drawn == [cfg.episode_impairments(e) for e in range(1, 301)]
    for d in drawn:
        assert d["wheel_noise_std_mps"] == 0.01 and len(d) == 2
    counts = {k: sum(k in d for d in drawn) for k in ("lidar_noise_std_m", "ray_dropout",
                                                       "map_latency_steps")}  # fmt: skip
    assert sum(counts.values()) == 300 and min(counts.values()) > 60  # each about 100 of 300
    sig = [d["lidar_noise_std_m"] for d in drawn if "lidar_noise_std_m" in d]
    assert 0 <= min(sig) < 0.03 and 0.17 < max(sig) <= 0.2
    two = make_config({"impairments": ranges, "impairments_per_episode": 2})
    assert all(len(two.episode_impairments(e)) == 3 for e in range(1, 50))
    everything = make_config({"impairments": ranges, "impairments_per_episode": 3})
    assert all(len(everything.episode_impairments(e)) == 4 for e in range(1, 20))
    for bad in (-1, 4):
        with pytest.raises(ValueError, match="impairments_per_episode"):
            make_config({"impairments": ranges, "impairments_per_episode": bad})


def test_clean_episode_share_leaves_that_share_unimpaired_and_the_rest_as_drawn_without_it():
    ranges = {"lidar_noise_std_m": [0.0, 0.2], "packet_loss": [0.1, 0.4]}
    base = make_config({"bf16": False, "impairments": ranges, "impairments_per_episode": 1})
    half = make_config(
        {"bf16": False, "impairments": ranges, "impairments_per_episode": 1,
         "clean_episode_share": 0.5}
    )  # fmt: skip
    drawn = [half.episode_impairments(e) for e in range(1, 401)]
    clean = sum(d == {} for d in drawn)
    assert 160 < clean < 240  # Binomial(400, 0.5): mean 200, SD 10
    assert all(d == base.episode_impairments(e) for e, d in enumerate(drawn, 1) if d)
    assert all(base.episode_impairments(e) for e in range(1, 401))  # packet_loss >= 0.1: never none
    every = make_config({"bf16": False, "impairments": ranges, "clean_episode_share": 1.0})
    assert all(every.episode_impairments(e) == {} for e in range(1, 50))
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="clean_episode_share"):
            make_config({"bf16": False, "impairments": ranges, "clean_episode_share": bad})


@pytest.mark.slow
def test_training_under_impairments_draws_them_per_episode_and_resumes_identically(tmp_path):
    imp = '{"lidar_noise_std_m": [0.0, 0.2], "packet_loss": [0.1, 0.4], "message_latency_steps": [0, 2]}'
    sets = ["bf16=false", f"impairments={imp}", "beta_every=1", "beta_decay=0.5"]
    run(tmp_path / "straight", 3, sets=sets)
    run(tmp_path / "split", 1, sets=sets)
    run(tmp_path / "split", 3, resume=True, sets=sets)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    assert all(torch.equal(a["policy"][k], b["policy"][k]) for k in a["policy"])
    cfg = load_config(SMOKE, sets)
    history = json.loads(a["history"])
    from bulletform.impairments import Impairments

    drawn = [Impairments.from_any(cfg.episode_impairments(e)).changed() for e in (1, 2, 3)]
    assert [h["impairments"] for h in history] == drawn
    assert history[-1]["learner_share"] > 0  # the learner drove on the impaired links


def test_relative_loss_weighs_each_robot_by_its_label_size():
    from bulletform.learning.dagger import action_loss

    pred = torch.tensor([[0.0, 0.0], [0.0, 0.0]])
    target = torch.tensor([[0.01, 0.0], [1.0, 0.0]])
    # the paper's MSE: the large label's error dominates
    assert action_loss(pred, target).item() == pytest.approx((0.01**2 + 1.0) / 4)
    floor = 0.05
    w = np.array([1 / (0.01**2 + floor**2), 1 / (1.0 + floor**2)])
    w = w / w.mean()
    by_hand = (w[0] * 0.01**2 + w[1] * 1.0) / 4
    assert action_loss(pred, target, floor).item() == pytest.approx(by_hand, rel=1e-6)
    # the small label's share of the loss grows by the weights' ratio (about 380 here)
    assert w[0] / w[1] == pytest.approx((1.0 + floor**2) / (0.01**2 + floor**2))
    with pytest.raises(ValueError, match="relative_loss_floor"):
        make_config({"relative_loss_floor": -0.1})


def test_the_early_stop_window_is_the_mean_of_the_last_20_s_by_brute_force():
    from bulletform.learning.collect import TrailingMean

    rng = np.random.default_rng(0)
    times = np.cumsum(rng.uniform(0.01, 0.5, 300))
    values = rng.uniform(0, 1, 300)
    window = TrailingMean(20.0)
    for k, (t, v) in enumerate(zip(times, values, strict=True)):
        inside = times[: k + 1] >= t - 20.0 - 1e-9
        assert window.add(t, v) == pytest.approx(values[: k + 1][inside].mean(), abs=1e-12)


def test_lattice_start_share_starts_on_an_exact_triangulation(tmp_path):
    """share 1: every episode on the lattice patch (every Gabriel edge at d*, by hand); share 0:
    the seed's random start; about half with 0.5; the same episode the same start (resume)."""
    from bulletform.graph import gabriel_edges

    sets = ["threads=1", "seed=3", "eval_trials=0", "num_robots=6"]
    every = DaggerTrainer(load_config(SMOKE, sets + ["lattice_start_share=1"]), tmp_path / "all")
    half = DaggerTrainer(load_config(SMOKE, sets + ["lattice_start_share=0.5"]), tmp_path / "half")
    plain = DaggerTrainer(load_config(SMOKE, sets), tmp_path / "plain")
    try:
        on_lattice = 0
        for e in range(1, 11):
            _, a = every.start(e)
            p = a["positions"]
            d = np.linalg.norm(p[gabriel_edges(p)[:, 0]] - p[gabriel_edges(p)[:, 1]], axis=1)
            np.testing.assert_allclose(d, 2.0, atol=2e-3)  # settled by under a millimetre each
            _, h = half.start(e)
            _, r = plain.start(e)
            assert a["formation_error"] < 1e-3 < r["formation_error"]
            same = np.allclose(h["positions"], p, atol=1e-9)
            assert same or np.allclose(h["positions"], r["positions"], atol=1e-9)
            on_lattice += same
            assert np.allclose(every.start(e)[1]["positions"], p)
        assert 0 < on_lattice < 10
    finally:
        for t in (every, half, plain):
            t.close()


@pytest.mark.parametrize("bad", ["lattice_start_share=1.5", "task=line,lattice_start_share=0.5"])
def test_lattice_start_share_is_checked(bad):
    with pytest.raises(ValueError, match="lattice_start_share"):
        load_config(SMOKE, bad.split(","))


def test_teacher_low_gain_scales_the_labels_of_a_formed_team(tmp_path):
    """Eq. (7) is linear in K_c and a formed team's wheel speeds are far from saturation, so
    below 5 % the labels with ``teacher_low_gain = 1`` are twice the paper's (K_c = 0.5)."""
    sets = ["threads=1", "seed=3", "eval_trials=0", "lattice_start_share=1", "expert=paper"]
    paper = DaggerTrainer(load_config(SMOKE, sets), tmp_path / "paper")
    high = DaggerTrainer(load_config(SMOKE, sets + ["teacher_low_gain=1.0"]), tmp_path / "high")
    try:
        for e in (1, 2):
            _, a = paper.start(e)
            _, b = high.start(e)
            assert a["formation_error"] < 0.05 and np.array_equal(a["positions"], b["positions"])
            assert np.abs(a["expert_action"]).max() > 1e-5  # settled: not exactly on the lattice
            np.testing.assert_allclose(
                b["expert_action"], 2 * a["expert_action"], rtol=1e-5, atol=1e-8
            )
    finally:
        paper.close()
        high.close()


@pytest.mark.parametrize("bad", ["teacher_low_gain=0", "task=line,teacher_low_gain=1.0"])
def test_teacher_low_gain_is_checked(bad):
    with pytest.raises(ValueError, match="teacher_low_gain"):
        load_config(SMOKE, bad.split(","))


def test_resume_takes_a_stage_that_has_not_begun(tmp_path):
    """A stage may be added or changed on resume before its start (the run so far does not
    depend on it); a change to a stage that has begun, or to the data set's team sizes, is
    refused."""
    from bulletform.recipes import read_recipe

    def cfg(stages, episodes=2):
        values = {**read_recipe(SMOKE), "threads": 1, "episodes": episodes, "stages": stages}
        values["team_sizes"] = [4, 5]
        return make_config(values)

    first = [{"start": 2, "lr": 5e-5}]
    train(cfg(first), tmp_path / "r")
    later = first + [{"start": 3, "lr": 2e-5, "updates_per_episode": 3}]
    train(cfg(later, 3), tmp_path / "r", resume=True)  # added before its start: taken
    assert torch.load(tmp_path / "r" / "checkpoint.pt", weights_only=True)["episode"] == 3
    saved = json.loads((tmp_path / "r" / "config.json").read_text())  # the settings in force
    assert (saved["episodes"], saved["stages"]) == (3, later)
    with pytest.raises(ValueError, match=r"differs from the run's in \['stages'\]"):
        train(cfg([{"start": 2, "lr": 4e-5}, later[1]], 4), tmp_path / "r", resume=True)
    assert json.loads((tmp_path / "r" / "config.json").read_text()) == saved  # refused: kept
    with pytest.raises(ValueError, match=r"\['stages'\]"):  # the stage at 3 has begun by now
        train(cfg(later[:1] + [{"start": 3, "lr": 3e-5}], 4), tmp_path / "r", resume=True)
    with pytest.raises(ValueError, match=r"\['stages'\]"):  # a size the data set lacks
        train(cfg(later + [{"start": 5, "team_sizes": [4, 6]}], 5), tmp_path / "r", resume=True)
    train(cfg(later + [{"start": 5, "team_sizes": [5]}], 5), tmp_path / "r", resume=True)
