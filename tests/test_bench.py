"""``make bench`` smoke run: it writes the keys the performance issue names, and its ray counts
nest as exact culling requires (timings are reported by the benchmark, never asserted)."""

import json

import numpy as np
import pytest

from bulletform.cli import bench

pytestmark = pytest.mark.slow  # simulator runs and training (--training-quick: no Ray)


def test_bench_writes_the_issue_keys(tmp_path, capsys):
    out = tmp_path / "results.json"
    assert (
        bench.main(
            ["--out", str(out), "--reps", "1", "--steps", "2", "--loop-repeats", "2"]
            + ["--loop-sizes", "5", "20"]  # the closed loop's keys at two sizes (N = 50 costs 15 s)
            + ["--dataset-records", "40", "--dataset-batches", "3"]
            + ["--vector-sizes", "1", "2", "--vector-steps", "2"]
            + ["--training-updates", "2", "--training-quick"]
        )
        == 0
    )
    res = json.loads(out.read_text())
    for n in ("5", "20"):  # RecordRosbag's cost: its keys, and a bag that holds something
        rec = res["recording"][n]
        assert rec["recorded_step_ms"] > 0 and rec["plain_step_ms"] > 0
        assert rec["bag_mb_per_sim_minute"] > 0
    assert min(res["env_step"][n]["median_step_ms_one_ray_thread"] for n in ("5", "9")) > 0
    vec = res["vector_env"]  # team steps per second per K and vector mode
    assert set(vec) == {"1", "2"}
    for r in vec.values():
        assert min(r["sync"], r["async"], r["native"]) > 0
        assert r["native_over_sync"] == r["native"] / r["sync"]
    lidar = res["lidar"]
    for key in (
        "maps_per_s",
        "speedup_vs_full_scan",
        "speedup_without_redundant_skip",
        "speedup_casting_returning_rays_only",
    ):
        assert lidar[key] > 0
    # 9 robots x 16 rings x 900 azimuths; the culled sets are nested inside the full scan, and
    # every marked cell was marked by a cast ray
    assert lidar["rays_full_scan"] == 9 * 16 * 900
    assert lidar["rays_cast_per_step"] == lidar["rays_cast_pass1"] + lidar["rays_cast_pass2"]
    assert 0 < lidar["map_cells_marked"] <= lidar["rays_cast_per_step"]
    assert lidar["rays_cast_per_step"] <= lidar["rays_cast_without_redundant_skip"]
    assert (
        0
        < lidar["rays_returning_a_robot"]
        <= lidar["rays_cast_without_redundant_skip"]
        <= lidar["rays_cast_before_height_trim"]
        <= lidar["rays_cast_one_box_per_robot"]
        < lidar["rays_full_scan"]
    )
    assert res["gabriel"]["n1000_ms"] > 0
    assert set(res["gabriel"]["ms_vs_n"]) == {"10", "30", "100", "300", "1000"}
    assert (
        "dense_ms" in res["gabriel"]["ms_vs_n"]["10"]
        and "dense_ms" not in res["gabriel"]["ms_vs_n"]["30"]
    )
    pol = res["policy"]
    assert set(pol["ms_per_robot_step"]) == {"5", "9", "20"}
    assert set(pol["random_maps_fast_ms_per_robot_step"]) == {"5", "9", "20"}
    assert pol["fast_vs_eager"] > 0 and pol["fast_max_abs_error"] <= 1e-4
    loop = res["closed_loop"]
    for key in ("sim_s_per_wall_s", "expert_sim_s_per_wall_s"):
        assert set(loop[key]) == {"5", "20"} and min(loop[key].values()) > 0
        for n, median in loop[key].items():  # the median is of the recorded runs
            runs = loop["runs"][f"{key}/{n}"]
            assert len(runs) == 2 and median == float(np.median(runs))
    # the physics is part of each expert run: its time per step is below the run's wall time per step
    dt = 0.05
    for n in ("5", "20"):
        physics = loop["runs"][f"expert_physics_ms_per_step/{n}"]
        rates = loop["runs"][f"expert_sim_s_per_wall_s/{n}"]
        assert len(physics) == 2 and all(
            0 < ms < 1e3 * dt / rate for ms, rate in zip(physics, rates, strict=True)
        )
        assert loop["expert_physics_ms_per_step"][n] == float(np.median(physics))
        assert loop["expert_physics_bound_sim_s_per_wall_s"][n] == 1e3 * dt / float(
            np.median(physics)
        )
    assert res["machine"]["cores"] >= 1 and res["machine"]["torch"] and res["machine"]["cpu_isa"]
    data = res["dataset"]  # grown in 4 stages to 40 snapshots, read after each
    assert [r["records"] for r in data["stages"]] == [0, 10, 20, 30, 40]
    assert all(r["peak_rss_mb"] >= r["rss_mb"] > 0 for r in data["stages"])
    assert data["stages"][-1]["disk_mb"] == 40 * (5 * 1250 + 4 + 40) / 2**20
    tr = res["training"]  # the learner's paths side by side on the same mini-batches
    assert tr["updates"] == 2 and tr["fast_updates_per_s"] > 0 and tr["plain_updates_per_s"] > 0
    assert tr["fast_vs_plain"] == tr["plain_ms_per_update"] / tr["fast_ms_per_update"]
    assert tr["max_grad_diff_rel_first_batch"] <= tr["grad_tolerance_rel"] == 1e-3
    assert (
        tr["weight_tolerance_2_updates"] == 2 * tr["plain_fp32_vs_fp64_max_weight_diff_2_updates"]
    )
    assert min(tr[f"{d}_snapshots_per_s_N{n}"] for d in ("expert", "learner") for n in (5, 9)) > 0
    assert tr["round_collect_s_K0"] > 0 and "round_collect_s_K1" not in tr  # --training-quick
    printed = capsys.readouterr().out
    assert "closed loop N=20" in printed and "data set 40 snapshots" in printed
    assert "learner updates/s (fast/plain)" in printed
    assert "vector env K=2 N=5 (native)" in printed
