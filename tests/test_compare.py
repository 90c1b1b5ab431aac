"""Paired comparison of evaluation folders (``python -m bulletform compare``), on hand-made rows."""

import json
import math

import pytest

from bulletform.cli import compare as cli
from bulletform.evaluation.compare import Source, compare, load_rows, sign_test, summarise


def _row(seed, err, ctrl="triangulation", n=9, task="triangulation", ok=None, **extra):
    row = {
        "group": "oneoff",
        "task": task,
        "controller": ctrl,
        "num_robots": n,
        "seed": seed,
        "duration_s": 60.0,
        "handover_s": 0.0,
        "group_error": err,
        "success_10": err <= 0.10 if ok is None else ok,
        "physics": "120 Hz",
        "cpu": "AMD EPYC",
    }
    row.update(extra)
    return row


def _folder(tmp_path, name, rows, tail=""):
    d = tmp_path / name
    d.mkdir()
    (d / "trials.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + tail)
    return d


def test_sign_test_matches_the_binomial_by_hand():
    assert sign_test(1, 4) == pytest.approx(2 * (1 + 5) / 32)  # 0.375
    assert sign_test(0, 8) == pytest.approx(2 / 256)
    assert sign_test(8, 0) == pytest.approx(2 / 256)
    assert sign_test(3, 3) == 1.0  # the tail passes 1/2: capped
    assert sign_test(0, 0) == 1.0
    # 6 of 20 against 14: 2 * sum_{i<=6} C(20, i) / 2^20
    tail = sum(math.comb(20, i) for i in range(7))
    assert sign_test(6, 14) == pytest.approx(2 * tail / 2**20)
    with pytest.raises(ValueError):
        sign_test(-1, 2)


def test_summarise_by_hand():
    s = summarise([2.0, 4.0, 12.0], [True, True, False])
    assert (s.n, s.median, s.mean, s.success_10, s.worst) == (3, 4.0, 6.0, 2, 12.0)
    assert s.sd == pytest.approx(math.sqrt(((2 - 6) ** 2 + (4 - 6) ** 2 + (12 - 6) ** 2) / 2))
    assert summarise([5.0], [True]).sd == 0.0


def test_rows_pair_by_start_latest_row_wins_and_cut_lines_are_skipped(tmp_path):
    a = _folder(
        tmp_path,
        "a",
        [_row(1, 0.05), _row(2, 0.20), _row(2, 0.08), _row(3, 0.04)],  # seed 2 rerun: 8 %
        tail='{"task": "triangulation", "seed": 4, "gro',  # cut by an interruption
    )
    b = _folder(
        tmp_path, "b", [_row(1, 0.06, ctrl="x.pt"), _row(2, 0.07, ctrl="x.pt"), _row(9, 0.5)]
    )
    rows = load_rows(Source(a))
    assert sorted(k[2] for k in rows) == [1, 2, 3]
    assert rows[("triangulation", 9, 2, 60.0, 0.0, "", "")]["group_error"] == 0.08
    text = compare([Source(a), Source(b)])
    assert "N = 9, 60 s: 2 starts" in text  # seeds 1 and 2 only
    # A: 5 and 8 % -> median 6.5; B: 6 and 7 % -> median 6.5, lower on seed 2, higher on seed 1
    assert "| A | 2 | 6.50 | 6.50 ± 2.12 | 2 / 2 | 8.00 | — |" in text
    assert "lower on 1, higher on 1; sign test p = 1" in text
    assert "| 1 | 5.00 | 6.00 |" in text


def test_groups_split_by_team_size_and_mark_failures(tmp_path):
    a = _folder(tmp_path, "a", [_row(1, 0.05, n=8), _row(1, 0.12, n=9)])
    b = _folder(tmp_path, "b", [_row(1, 0.04, n=8), _row(1, 0.30, n=9)])
    text = compare([Source(a), Source(b)])
    assert "N = 8, 60 s: 1 starts" in text and "N = 9, 60 s: 1 starts" in text
    assert "| 1 | 12.00 ✗ | 30.00 ✗ |" in text
    assert "0 / 1" in text


def test_controller_must_be_named_where_several_share_starts(tmp_path):
    rows = [_row(1, 0.01, ctrl="expert"), _row(1, 0.05), _row(2, 0.02, ctrl="expert")]
    a = _folder(tmp_path, "a", rows)
    b = _folder(tmp_path, "b", [_row(1, 0.06, ctrl="y.pt"), _row(2, 0.07, ctrl="y.pt")])
    with pytest.raises(ValueError, match="a@expert"):
        load_rows(Source(a))
    assert sorted(k[2] for k in load_rows(Source.parse(f"{a}@expert"))) == [1, 2]
    text = compare([Source.parse(f"{a}@triangulation"), Source(b)])
    assert "1 starts" in text and "| A | 1 | 5.00" in text
    with pytest.raises(ValueError, match="controller 'nobody'"):
        load_rows(Source.parse(f"{a}@nobody"))
    with pytest.raises(ValueError, match="nothing after '@'"):
        Source.parse(f"{a}@")


def test_differences_between_sources_are_noted(tmp_path):
    a = _folder(tmp_path, "a", [_row(1, 0.05)])
    b = _folder(tmp_path, "b", [_row(1, 0.05, cpu="Intel Xeon"), _row(2, 0.05, physics="240 Hz")])
    text = compare([Source(a), Source(b)])
    assert "differ in CPU" in text and "differ in physics" in text
    assert "B: rows ran on 2 physics" in text


def test_cli_refusals_and_output_file(tmp_path, capsys):
    a = _folder(tmp_path, "a", [_row(1, 0.05)])
    b = _folder(tmp_path, "b", [_row(2, 0.05)])
    assert cli.main([str(a), str(b)]) == 2
    assert "share no start" in capsys.readouterr().err
    assert cli.main([str(a)]) == 2
    assert "at least two" in capsys.readouterr().err
    assert cli.main([str(a), str(tmp_path / "missing")]) == 2
    assert "no trials.jsonl" in capsys.readouterr().err
    c = _folder(tmp_path, "c", [_row(1, 0.09)])
    out = tmp_path / "cmp" / "a-c.md"
    assert cli.main([str(a), str(c), "--summary-only", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert out.read_text() == printed
    assert "| seed |" not in printed and "lower on 0, higher on 1" in printed


def test_impaired_rows_pair_apart_from_clean_ones(tmp_path):
    noisy = '{"lidar_noise_std_m": 0.2}'
    a = _folder(tmp_path, "a", [_row(1, 0.05), _row(1, 0.02, impairments=noisy)])
    b = _folder(tmp_path, "b", [_row(1, 0.04), _row(1, 0.03, impairments=noisy)])
    text = compare([Source(a), Source(b)])
    assert "N = 9, 60 s: 1 starts" in text
    assert f"impairments `{noisy}`: 1 starts" in text
    assert "| 1 | 5.00 | 4.00 |" in text and "| 1 | 2.00 | 3.00 |" in text


def test_a_label_that_held_two_networks_is_named(tmp_path):
    a = _folder(
        tmp_path,
        "a",
        [_row(1, 0.05, policy_sha256="aa" * 32), _row(1, 0.04, policy_sha256="bb" * 32)],
    )
    b = _folder(tmp_path, "b", [_row(1, 0.06, ctrl="x.pt")])
    text = compare([Source(a), Source(b)])
    assert "rows of weights aaaaaaaa... were replaced by later rows of bbbbbbbb..." in text
    assert "| 1 | 4.00 | 6.00 |" in text


def test_group_title_names_faults_and_start_apart():
    # a group: task, N, duration, hand-over, impairments, start
    from bulletform.evaluation.compare import _group_title

    noisy = '{"lidar_noise_std_m": 0.2}'
    assert _group_title(("triangulation", 5, 30.0, 0.0, "", "lattice")) == (
        "triangulation, N = 5, 30 s, start lattice"
    )
    assert _group_title(("triangulation", 9, 60.0, 0.0, noisy, "lattice")).endswith(
        f"impairments `{noisy}`, start lattice"
    )
    assert _group_title(("triangulation", 9, 60.0, 0.0, noisy, "")).endswith(f"`{noisy}`")


def test_several_groups_are_pooled_into_one_sign_test(tmp_path):
    # N = 8: B lower on seeds 1, 2, higher on 3; N = 9: B lower on 1, 2, 3, tied on 4.
    a = [_row(s, e, n=8) for s, e in ((1, 0.05), (2, 0.06), (3, 0.02))]
    a += [_row(s, 0.04, n=9) for s in (1, 2, 3, 4)]
    b = [_row(s, e, n=8) for s, e in ((1, 0.01), (2, 0.02), (3, 0.03))]
    b += [_row(s, e, n=9) for s, e in ((1, 0.01), (2, 0.02), (3, 0.03), (4, 0.04))]
    c = [_row(s, 0.5, n=n) for n in (8, 9) for s in (1, 2, 3, 4)]
    fa, fb, fc = (_folder(tmp_path, x, r) for x, r in (("a", a), ("b", b), ("c", c)))
    text = compare([Source(fa), Source(fb), Source(fc)])
    assert "## All 2 groups: 7 starts" in text
    # B: 5 lower, 1 higher (the tie left out): 2 * (1 + 6) / 64
    assert f"| B | lower on 5, higher on 1; sign test p = {2 * 7 / 64:.3g} |" in text
    assert f"| C | lower on 0, higher on 7; sign test p = {2 / 128:.3g} |" in text
    one = compare([Source(fa), Source(_folder(tmp_path, "d", b[:3]))])
    assert "## All" not in one  # a single group has nothing to pool
