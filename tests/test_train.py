"""DAgger trainer smoke runs: resume is exact, bad configs and run dirs are refused."""

import json

import pytest
import torch

from bulletform.learning.config import load_config, make_config
from bulletform.learning.dagger import DaggerTrainer
from bulletform.policy.checkpoint import load_policy
from bulletform.train import main

SMOKE = "train/smoke.toml"


def run(tmp, episodes, resume=False):
    cfg = load_config(SMOKE, [f"episodes={episodes}", "threads=1"])
    t = DaggerTrainer(cfg, tmp, resume=resume)
    try:
        t.train()
    finally:
        t.close()


def test_smoke_run_writes_checkpoint_policy_and_tensorboard(tmp_path):
    assert main(["--config", SMOKE, "--run-dir", str(tmp_path / "r"), "--set", "threads=1"]) == 0
    r = tmp_path / "r"
    assert (r / "checkpoint.pt").exists() and (r / "policy.pt").exists()
    assert list(r.glob("events.out.tfevents.*"))
    summary = json.loads((r / "train_summary.json").read_text())
    assert summary["sessions"][0]["episodes"] == 4
    pol = load_policy(r / "policy.pt")
    assert pol.task == "triangulation"


def test_resume_gives_identical_weights(tmp_path):
    run(tmp_path / "straight", 4)
    run(tmp_path / "split", 2)
    run(tmp_path / "split", 4, resume=True)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    assert a["dataset_count"] == b["dataset_count"]
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k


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
