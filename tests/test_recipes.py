"""Recipes as diffs (``extends``) and curricula inside one run (``[[stages]]``)."""

import json

import pytest
import torch

from bulletform.learning.config import STAGE_KEYS, load_config, make_config
from bulletform.learning.dagger import DaggerTrainer
from bulletform.recipes import read_recipe


def write(path, text):
    path.write_text(text)
    return path


def test_extends_takes_the_parents_keys_and_the_childs_win(tmp_path):
    write(
        tmp_path / "base.toml",
        'task = "triangulation"\nepisodes = 10\nlr = 1e-3\n[impairments]\nray_dropout = 0.1\n',
    )
    (tmp_path / "sub").mkdir()
    write(tmp_path / "sub" / "child.toml", 'extends = "../base.toml"\nepisodes = 20\n')
    write(
        tmp_path / "grand.toml",
        'extends = "sub/child.toml"\nlr = 5e-5\n[impairments]\npacket_loss = 0.2\n',
    )
    values = read_recipe(tmp_path / "grand.toml")
    # a table is replaced whole: the parent's ray_dropout is gone
    assert values == {
        "task": "triangulation",
        "episodes": 20,
        "lr": 5e-5,
        "impairments": {"packet_loss": 0.2},
    }
    cfg = load_config(tmp_path / "grand.toml", ["seed=3"])
    assert (cfg.episodes, cfg.lr, cfg.seed, cfg.impairments) == (20, 5e-5, 3, {"packet_loss": 0.2})


def test_extends_a_missing_file_or_a_cycle_names_the_chain(tmp_path):
    write(tmp_path / "a.toml", 'extends = "b.toml"\n')
    write(tmp_path / "b.toml", 'extends = "gone.toml"\n')
    with pytest.raises(
        ValueError, match=r"no file .*gone.toml \(chain .*a.toml -> .*b.toml -> .*gone.toml"
    ):
        read_recipe(tmp_path / "a.toml")
    write(tmp_path / "b.toml", 'extends = "c.toml"\n')
    write(tmp_path / "c.toml", 'extends = "a.toml"\n')
    with pytest.raises(ValueError, match=r"cycle .*a.toml -> .*b.toml -> .*c.toml -> .*a.toml"):
        read_recipe(tmp_path / "a.toml")
    with pytest.raises(FileNotFoundError):
        read_recipe(tmp_path / "none.toml")


STAGED = {
    "episodes": 10,
    "team_sizes": [5],
    "lr": 1e-4,
    "beta_start": 1.0,
    "beta_every": 2,
    "beta_decay": 0.5,
    "stages": [
        {"start": 4, "lr": 2e-5, "team_sizes": [4, 9]},
        {"start": 7, "beta_start": 0.2, "early_stop_error": 0.0},
    ],
}


def test_a_stage_changes_its_keys_from_its_start_on_and_builds_on_the_one_before():
    cfg = make_config(STAGED)
    assert cfg.at(3).lr == 1e-4 and cfg.at(3).team_sizes == (5,)
    assert cfg.at(4).lr == 2e-5 and cfg.at(4).team_sizes == (4, 9)
    late = cfg.at(9)
    assert (late.lr, late.team_sizes, late.early_stop_error) == (2e-5, (4, 9), 0.0)
    assert cfg.all_team_sizes() == (5, 4, 9)
    # the paper's schedule up to the stage that sets beta_start, which restarts the decay there
    assert [cfg.at(e).beta(e) for e in (1, 2, 3, 6)] == [1.0, 0.5, 0.5, 0.125]
    # ... as a new run's: the stage's 2nd episode is its first decayed one (beta_every = 2)
    assert [cfg.at(e).beta(e) for e in (7, 8, 9, 10)] == [0.2, 0.1, 0.1, 0.05]
    new_run = make_config({"beta_start": 0.2, "beta_every": 2, "beta_decay": 0.5})
    assert [new_run.beta(e) for e in (1, 2, 3, 4)] == [0.2, 0.1, 0.1, 0.05]
    assert make_config({"episodes": 3}).at(2) == make_config({"episodes": 3})
    # episodes drawn inside a stage draw from its sizes
    assert {cfg.at(e).episode_num_robots(e) for e in range(4, 11)} <= {4, 9}


@pytest.mark.parametrize(
    "stages, message",
    [
        ([], r"stages.*non-empty list"),
        ([{"lr": 1e-5}], r"stage 1: needs start"),
        (
            [{"start": 5}, {"start": 3}],
            r"stage 2: start = 3 must lie after the previous stage's start \(5\)",
        ),
        ([{"start": 11}], r"stage 1: start = 11 .* at most episodes = 10"),
        ([{"start": 4, "gnn_hops": 2}], r"stage 1: key\(s\) gnn_hops cannot change within a run"),
        ([{"start": 4, "lrr": 2}], r"stage 1: key\(s\) lrr cannot change"),
        ([{"start": 4, "lr": "fast"}], r"stage 1: config key 'lr': expected float"),
        ([{"start": 4, "lr": -1.0}], r"stage 1 \(start = 4\): impossible value for lr=-1.0"),
    ],
)
def test_bad_stage_lists_are_refused_naming_the_stage_and_the_key(stages, message):
    with pytest.raises(ValueError, match=message):
        make_config({"episodes": 10, "stages": stages})


def test_stage_team_sizes_need_a_mixed_size_run():
    with pytest.raises(ValueError, match="stage 1: team_sizes needs team_sizes"):
        make_config({"episodes": 10, "stages": [{"start": 2, "team_sizes": [4]}]})


def test_a_stage_may_start_a_new_data_set_and_change_the_teacher():
    cfg = make_config(
        {
            "episodes": 12,
            "stages": [
                {"start": 4, "new_data_set": True, "expert": "lattice"},
                {"start": 7, "lr": 1e-5},
                {"start": 9, "new_data_set": True},
            ],
        }
    )
    assert [cfg.data_set_start(e) for e in (1, 3, 4, 8, 9, 12)] == [1, 1, 4, 4, 9, 9]
    assert (cfg.at(3).expert, cfg.at(4).expert, cfg.at(12).expert) == ("paper",) + ("lattice",) * 2
    assert not hasattr(cfg.at(9), "new_data_set") and cfg.at(9).lr == 1e-5
    assert make_config({"episodes": 3}).data_set_start(3) == 1


@pytest.mark.parametrize(
    "values, message",
    [
        ({"stages": [{"start": 4, "new_data_set": "yes"}]}, r"stage 1: new_data_set must be true"),
        (
            {"prior_data": "runs/a/dataset", "stages": [{"start": 4, "new_data_set": True}]},
            r"stage 1: new_data_set cannot be combined with prior_data",
        ),
        (
            {"episodes_per_round": 2, "stages": [{"start": 4, "new_data_set": True}]},
            r"stage 1: new_data_set at start = 4 must begin a round of episodes_per_round = 2",
        ),
        (
            {"stages": [{"start": 4, "expert": "oracle"}]},
            r"stage 1 \(start = 4\): impossible value for expert='oracle' \(one of",
        ),
    ],
)
def test_bad_new_data_sets_and_teachers_are_refused_naming_the_stage(values, message):
    with pytest.raises(ValueError, match=message):
        make_config({"episodes": 10, **values})


def test_every_stage_key_is_a_config_field():
    cfg = make_config({})
    assert all(hasattr(cfg, k) for k in STAGE_KEYS)


@pytest.mark.slow
def test_a_staged_run_uses_each_stages_settings_and_resumes_identically(tmp_path):
    recipe = write(
        tmp_path / "staged.toml",
        'extends = "' + str((__import__("pathlib").Path("train/smoke.toml")).resolve()) + '"\n'
        "episodes = 4\nthreads = 1\nteam_sizes = [5]\n"
        "[[stages]]\nstart = 3\nteam_sizes = [4]\nlr = 3e-5\nupdates_per_episode = 1\n"
        '[[stages]]\nstart = 4\nnew_data_set = true\nexpert = "lattice"\n',
    )
    cfg = load_config(recipe)

    class Killed(Exception):
        pass

    def killed_after(episodes):
        def on_checkpoint(episode):
            if episode == episodes:
                raise Killed

        return on_checkpoint

    def train(run_dir, stop_after=None, resume=False):
        t = DaggerTrainer(cfg, run_dir, resume=resume)
        try:
            t.train(killed_after(stop_after))
        except Killed:
            pass
        finally:
            t.close()
        return t

    t = train(tmp_path / "straight")
    history = json.loads((tmp_path / "straight" / "config.json").read_text())
    assert history["stages"] == [
        {"start": 3, "team_sizes": [4], "lr": 3e-5, "updates_per_episode": 1},
        {"start": 4, "new_data_set": True, "expert": "lattice"},
    ]
    assert [g["lr"] for g in t.optim.param_groups] == [3e-5]
    rows = t.history
    assert (
        [r["num_robots"] for r in rows]
        == [5, 5, 4, 4]
        == [cfg.at(e).episode_num_robots(e) for e in range(1, 5)]
    )
    # episode 4 adds to (and its updates draw from) a data set of its own, labelled by its teacher
    assert rows[3]["dataset_size"] == rows[3]["samples"]
    assert rows[2]["dataset_size"] == rows[0]["samples"] + rows[1]["samples"] + rows[2]["samples"]
    assert (tmp_path / "straight" / "dataset-ep0004" / "sizes.bin").stat().st_size == rows[3][
        "samples"
    ]
    assert set(t.collector._envs) == {(5, "paper"), (4, "paper"), (4, "lattice")}
    assert json.loads((tmp_path / "straight" / "config.json").read_text())["expert"] == "paper"
    train(tmp_path / "split", stop_after=3)  # killed after episode 3's checkpoint
    assert not (tmp_path / "split" / "dataset-ep0004").exists()
    train(tmp_path / "split", resume=True)
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoint.pt", weights_only=True)
    for k in a["policy"]:
        assert torch.equal(a["policy"][k], b["policy"][k]), k


def test_an_evaluate_protocol_extends_another(tmp_path):
    from bulletform.evaluation.protocol import load_protocol

    write(tmp_path / "base.toml", "trials = 20\nduration_s = 60.0\n")
    write(tmp_path / "short.toml", 'extends = "base.toml"\ntrials = 2\n')
    cfg = load_protocol(tmp_path / "short.toml")
    assert cfg["trials"] == 2 and cfg["duration_s"] == 60.0


CHAIN = {  # train/triangulation.toml's stage start -> the run of the shipped default's lineage
    1: "train/quick-triangulation-mean.toml",
    301: "experiments/triangulation-chain/robust-triangulation.toml",
    401: "experiments/triangulation-chain/robust-triangulation-clean.toml",
    441: "experiments/triangulation-chain/scale-triangulation-robust20.toml",
    501: "experiments/triangulation-chain/scale-triangulation-polish.toml",
    531: "experiments/tri-hold/hold-lattice-updates-gain1.toml",
}
PER_RUN = {  # keys a run of the chain sets for itself, not for what it learns
    "episodes", "seed", "init_policy", "threads", "num_robots", "eval_every", "eval_trials",
    "eval_other_num_robots", "keep_every", "stages", "beta_origin",
    "average_kept",  # how the one run ends (the mean of its last kept networks), after training
}  # fmt: skip


TAIL = 561  # the recipe's last stage: the sixth run's settings and data set at half its lr


def test_the_default_networks_one_run_recipe_is_its_six_run_lineage_and_a_tail():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    one_run = load_config(root / "train/triangulation.toml")
    starts = sorted(CHAIN)
    assert [s["start"] for s in one_run.stages] == starts[1:] + [TAIL]
    new_sets = [s.get("new_data_set", False) for s in one_run.stages]
    assert new_sets == [True] * (len(starts) - 1) + [False]
    ends = starts[1:] + [TAIL]
    # the tail: the last lineage run's every setting but the learning rate, halved
    last, tail = one_run.at(TAIL - 1).to_dict(), one_run.at(TAIL).to_dict()
    assert tail["lr"] == last["lr"] / 2 == 1e-5
    same = lambda d: {k: v for k, v in d.items() if k != "lr" and k not in PER_RUN}  # noqa: E731
    assert same(tail) == same(last)
    assert one_run.episodes - TAIL + 1 == 30
    # the shipped network's run (runs/tri-tail, experiments/tri-tail/) had this config (it ran
    # with --set threads=1; torch's threads are the machine's, not the recipe's)
    shipped = load_config(root / "experiments/tri-tail/tail-lr1e-5.toml").to_dict()
    assert {**shipped, "threads": 1} == {**one_run.to_dict(), "threads": 1}
    for start, end in zip(starts, ends, strict=True):
        run = load_config(root / CHAIN[start])
        assert end - start == run.episodes, CHAIN[start]
        stage = one_run.at(start).to_dict()
        want = run.to_dict()
        if start == 1:  # the one run's data set is kept per team size from its first episode on
            want["team_sizes"] = [5]
        assert {k: v for k, v in stage.items() if k not in PER_RUN} == {
            k: v for k, v in want.items() if k not in PER_RUN
        }, CHAIN[start]
        # β in the stage's k-th episode is β in the run's k-th episode
        assert [one_run.at(e).beta(e) for e in range(start, end)] == [
            run.beta(k) for k in range(1, run.episodes + 1)
        ], CHAIN[start]


def test_train_recipes_repeat_at_most_a_quarter_of_their_setting_lines():
    """Recipes as diffs: of the setting lines in ``train/*.toml`` (not comments, blank lines or
    table headers), at most 25 % also stand in another file there."""
    from collections import Counter
    from pathlib import Path

    files = sorted((Path(__file__).resolve().parents[1] / "train").glob("*.toml"))
    lines = {
        f: [
            s
            for s in (raw.strip() for raw in f.read_text().splitlines())
            if s and not s.startswith(("#", "["))
        ]
        for f in files
    }
    files_with = Counter(s for f in files for s in set(lines[f]))
    total = sum(len(v) for v in lines.values())
    repeated = sum(files_with[s] > 1 for v in lines.values() for s in v)
    assert len(files) >= 5 and repeated / total <= 0.25, (repeated, total)


def test_more_stages_are_appended_to_the_parents_stages(tmp_path):
    write(
        tmp_path / "base.toml",
        "episodes = 30\n[[stages]]\nstart = 11\nlr = 1e-4\n[[stages]]\nstart = 21\nlr = 5e-5\n",
    )
    write(
        tmp_path / "lever.toml",
        'extends = "base.toml"\nepisodes = 40\n[[more_stages]]\nstart = 31\nlr = 1e-5\n',
    )
    values = read_recipe(tmp_path / "lever.toml")
    assert [s["start"] for s in values["stages"]] == [11, 21, 31]
    assert [s["lr"] for s in values["stages"]] == [1e-4, 5e-5, 1e-5]
    assert "more_stages" not in values
    # the parent is read as it stands: its own stages are untouched
    assert [s["start"] for s in read_recipe(tmp_path / "base.toml")["stages"]] == [11, 21]
    # an appended stage that starts before the parent's last is out of order, named by number
    write(tmp_path / "early.toml", 'extends = "base.toml"\n[[more_stages]]\nstart = 15\n')
    with pytest.raises(ValueError, match="stage 3"):
        load_config(tmp_path / "early.toml")


def test_more_stages_without_a_parent_or_beside_stages_is_refused(tmp_path):
    write(tmp_path / "base.toml", "episodes = 30\n")
    write(tmp_path / "orphan.toml", "episodes = 30\n[[more_stages]]\nstart = 11\n")
    with pytest.raises(ValueError, match="name one with extends"):
        read_recipe(tmp_path / "orphan.toml")
    write(
        tmp_path / "both.toml",
        'extends = "base.toml"\n[[stages]]\nstart = 5\n[[more_stages]]\nstart = 11\n',
    )
    with pytest.raises(ValueError, match="not both"):
        read_recipe(tmp_path / "both.toml")
    write(tmp_path / "flat.toml", 'extends = "base.toml"\nmore_stages = 3\n')
    with pytest.raises(ValueError, match=r"expected \[\[more_stages\]\] tables"):
        read_recipe(tmp_path / "flat.toml")
    # a parent without stages: the appended ones are the run's stages
    write(tmp_path / "first.toml", 'extends = "base.toml"\n[[more_stages]]\nstart = 11\n')
    assert load_config(tmp_path / "first.toml").stages == ({"start": 11},)


def test_amend_stages_change_the_parents_stage_of_that_start_key_by_key(tmp_path):
    write(
        tmp_path / "base.toml",
        "episodes = 30\n[[stages]]\nstart = 11\nlr = 1e-4\nbeta_start = 0.5\n"
        "[[stages]]\nstart = 21\nlr = 5e-5\n",
    )
    write(
        tmp_path / "lever.toml",
        'extends = "base.toml"\n[[amend_stages]]\nstart = 11\nlr = 2e-4\n'
        "[[amend_stages]]\nstart = 21\nbatch_size = 32\n",
    )
    values = read_recipe(tmp_path / "lever.toml")
    assert values["stages"] == [
        {"start": 11, "lr": 2e-4, "beta_start": 0.5},  # lr changed, beta_start kept
        {"start": 21, "lr": 5e-5, "batch_size": 32},  # a key added
    ]
    assert "amend_stages" not in values
    # the parent is read as it stands
    assert read_recipe(tmp_path / "base.toml")["stages"][0]["lr"] == 1e-4
    cfg = load_config(tmp_path / "lever.toml")
    assert (cfg.at(10).lr, cfg.at(11).lr, cfg.at(21).lr) == (1e-4, 2e-4, 5e-5)
    assert (cfg.at(20).batch_size, cfg.at(21).batch_size) == (16, 32)
    # amended, then appended
    write(
        tmp_path / "both.toml",
        'extends = "base.toml"\nepisodes = 40\n[[amend_stages]]\nstart = 21\nlr = 1e-5\n'
        "[[more_stages]]\nstart = 31\nlr = 1e-6\n",
    )
    stages = read_recipe(tmp_path / "both.toml")["stages"]
    assert [(s["start"], s["lr"]) for s in stages] == [(11, 1e-4), (21, 1e-5), (31, 1e-6)]


@pytest.mark.parametrize(
    "text, message",
    [
        ("[[amend_stages]]\nstart = 15\nlr = 1e-5\n", r"no stage with start = 15 \(its stages start at: 11, 21\)"),
        ("[[amend_stages]]\nlr = 1e-5\n", "table 1: needs start"),
        ("[[amend_stages]]\nstart = 11\n", r"table 1 \(start = 11\) changes no key"),
        ("[[amend_stages]]\nstart = 11\nlr = 1\n[[amend_stages]]\nstart = 11\nlr = 2\n", "start = 11 amended twice"),
        ("amend_stages = 3\n", r"expected \[\[amend_stages\]\] tables"),
        ("[[stages]]\nstart = 5\n[[amend_stages]]\nstart = 11\nlr = 1\n", "not both"),
    ],
)  # fmt: skip
def test_bad_amend_stages_are_refused_naming_the_table(tmp_path, text, message):
    write(
        tmp_path / "base.toml",
        "episodes = 30\n[[stages]]\nstart = 11\nlr = 1e-4\n[[stages]]\nstart = 21\nlr = 5e-5\n",
    )
    write(tmp_path / "lever.toml", 'extends = "base.toml"\n' + text)
    with pytest.raises(ValueError, match=message):
        read_recipe(tmp_path / "lever.toml")
    write(tmp_path / "orphan.toml", "episodes = 30\n[[amend_stages]]\nstart = 11\nlr = 1\n")
    with pytest.raises(ValueError, match="name one with extends"):
        read_recipe(tmp_path / "orphan.toml")
    # a key no stage may change is refused by the config, naming the stage
    write(tmp_path / "key.toml", 'extends = "base.toml"\n[[amend_stages]]\nstart = 21\nseed = 3\n')
    with pytest.raises(ValueError, match="stage 2: key.s. seed cannot change"):
        load_config(tmp_path / "key.toml")


def test_the_tail_sizes_lever_is_the_recipe_but_for_its_last_stages_team_sizes():
    """``experiments/tri-tail-sizes/tail-sizes.toml`` amends the recipe's seventh stage only: it
    draws sizes 4-20 from episode 561 on, and every other setting is the recipe's."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    recipe = load_config(root / "train/triangulation.toml")
    lever = load_config(root / "experiments/tri-tail-sizes/tail-sizes.toml")
    assert lever.stages[:-1] == recipe.stages[:-1]
    assert lever.stages[-1] == {
        **recipe.stages[-1],
        "team_sizes": (4, 5, 5, 6, 7, 8, 9, 12, 16, 20),
    }
    assert 12 not in recipe.at(590).team_sizes and 16 in lever.at(561).team_sizes
    a, b = recipe.at(590).to_dict(), lever.at(590).to_dict()
    assert {k: v for k, v in a.items() if k != "team_sizes"} == {
        k: v for k, v in b.items() if k != "team_sizes"
    }


def test_the_fine_tune_control_holds_the_recipes_last_stage_settings():
    """``experiments/tri-finetune/control.toml`` folds the recipe's stages into flat keys: at the
    recipe's last episode every setting is the same but the run's own (its length, evaluation,
    torch threads, starting weights and β's origin)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    recipe = load_config(root / "train/triangulation.toml")
    last = recipe.at(recipe.episodes).to_dict()
    control = load_config(root / "experiments/tri-finetune/control.toml").to_dict()
    own = {"episodes", "eval_every", "init_policy", "beta_origin", "threads"}  # machine, not data
    assert set(last) == set(control)
    assert {k: v for k, v in control.items() if k not in own} == {
        k: v for k, v in last.items() if k not in own
    }
    assert control["init_policy"] == "triangulation"


def test_the_last_stage_beta_0_lever_is_the_recipe_but_for_its_last_stages_beta():
    """``experiments/tri-beta0-last/beta0.toml`` amends the recipe's last stage: every stage
    equals ``train/triangulation.toml``'s, and the last adds only ``beta_start = 0``, so from
    episode 561 on no robot follows its teacher (β = 0) and every other setting is the recipe's."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    recipe = load_config(root / "train/triangulation.toml")
    lever = load_config(root / "experiments/tri-beta0-last/beta0.toml")
    assert lever.stages[:-1] == recipe.stages[:-1]
    assert lever.stages[-1] == {**recipe.stages[-1], "beta_start": 0.0}
    for e in (1, 300, 400, 500, 560):
        assert lever.at(e).to_dict() == recipe.at(e).to_dict()
    assert recipe.at(561).beta(561) > 0.1 and lever.at(561).beta(575) == 0.0
    own = {"beta_start", "beta_origin"}
    a, b = recipe.at(590).to_dict(), lever.at(590).to_dict()
    assert {k: v for k, v in a.items() if k not in own} == {
        k: v for k, v in b.items() if k not in own
    }


def test_the_thread_timings_stage_2_config_holds_the_recipes_stage_2_settings():
    """``experiments/collect-threads/stage2.toml`` folds the recipe's second stage into flat keys:
    every setting equals the recipe's at episode 301 but the run's own (length, evaluation,
    kept networks, torch threads, starting weights and β's origin)."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    stage = load_config(root / "train/triangulation.toml").at(301).to_dict()
    flat = load_config(root / "experiments/collect-threads/stage2.toml").to_dict()
    own = {"episodes", "threads", "eval_every", "eval_other_num_robots", "keep_every"}
    own |= {"average_kept", "init_policy", "beta_origin"}
    assert {k: v for k, v in flat.items() if k not in own} == {
        k: v for k, v in stage.items() if k not in own
    }
