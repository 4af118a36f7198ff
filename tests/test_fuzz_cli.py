"""Fuzz `magic-mj train` with 200 random recipe mutations (issue 15).

Wrong types, out-of-range values, unknown keys, missing keys and nested tables where scalars go,
in a recipe file given to `train --config` (fresh output directory, an existing run, or
`--resume` of it). Every command must end with exit status 0, or 2 and one line on stderr; never a
traceback; and a refused command must leave an existing run directory byte for byte as it was.
Training itself is replaced by a stub (what would run is checked, nothing is trained), so the 200
commands take seconds.
"""

import copy
import json
import pathlib
import random

import pytest

from magic_mj import cli, runs
from magic_mj.learn import train as train_lib

BASE = {
    "task": "toy-comm",
    "method": "magic",
    "policy_preset": "pp_medium",
    "task_overrides": {"max_steps": 4, "n_agents": 3},
    "policy_overrides": {"hid_size": 8},
    "train": {"learner": "ppo", "num_envs": 4, "rollout_len": 4, "total_steps": 64, "lr": 3e-4,
              "checkpoint_every": 2, "ppo": {"epochs": 1, "num_minibatches": 2}},
}  # fmt: skip
VALUES = ["a lot", 8.5, -1, 0, 1, 2, 3, 1e30, -1e-3, True, False, None, [], [1, 2], {}, {"x": 1}, "", "ppo",
          "discrete", float("nan"), float("inf"), 2**40, "1", "none"]  # fmt: skip
RESUMABLE = {f.removeprefix("config.") for f in train_lib.RESUMABLE_FIELDS}


def paths(d, prefix=()):
    for k, v in d.items():
        yield (*prefix, k)
        if isinstance(v, dict):
            yield from paths(v, (*prefix, k))


def mutate(rng: random.Random) -> dict:
    recipe = copy.deepcopy(BASE)
    for _ in range(rng.randint(1, 3)):
        path = rng.choice(list(paths(recipe)) or [("task",)])
        parent = recipe
        for k in path[:-1]:
            parent = parent[k] if isinstance(parent.get(k), dict) else parent.setdefault(k, {})
        kind = rng.random()
        if kind < 0.6:
            parent[path[-1]] = rng.choice(VALUES)
        elif kind < 0.75:
            parent.pop(path[-1], None)
        else:
            parent[rng.choice(["bogus", "num-envs", "ppo", "learner", "max_steps"])] = rng.choice(VALUES)
    return recipe


def snapshot(d: pathlib.Path) -> dict:
    return {str(p.relative_to(d)): (p.read_bytes(), p.stat().st_mtime_ns) for p in d.rglob("*") if p.is_file()}


def test_200_mutated_recipes_end_in_rc_0_or_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(train_lib, "run_training", lambda *a, **k: {"updates": 0, "env_steps": 0, "env_sps": 0.0, "final": {}})
    existing = tmp_path / "existing"
    (tmp_path / "base.json").write_text(json.dumps(BASE))
    assert cli.main(["train", "--config", str(tmp_path / "base.json"), "--out", str(existing)]) == 0
    own = runs.read_run_recipe(existing).to_dict()
    pristine = snapshot(existing)
    rng = random.Random(15)
    outcomes = {0: 0, 2: 0}
    for i in range(200):
        recipe_path = tmp_path / f"r{i}.json"
        recipe_path.write_text(json.dumps(mutate(rng)))
        mode = rng.choice(["fresh", "existing", "resume"])
        out = tmp_path / f"fresh{i}" if mode == "fresh" else existing
        args = ["train", "--config", str(recipe_path), "--out", str(out), "--no-progress"]
        capsys.readouterr()
        rc = cli.main([*args, "--resume"] if mode == "resume" else args)
        err = capsys.readouterr().err
        assert rc in (0, 2), (rc, err)
        outcomes[rc] += 1
        if rc == 2:
            assert len(err.strip().splitlines()) == 1 and err.startswith("magic-mj train: error:"), err
            if mode == "fresh":
                assert not out.exists(), f"refused command {i} left {out}"
        if mode != "fresh":
            if rc == 2 or mode == "existing":
                assert snapshot(existing) == pristine, f"command {i} ({mode}, rc {rc}) changed the run: {err}"
            else:  # an accepted resume may only change what a resumed run may change
                now = runs.read_run_recipe(existing).to_dict()
                changed = {k for k in own["train"] if own["train"][k] != now["train"][k]}
                assert {k: v for k, v in own.items() if k != "train"} == {k: v for k, v in now.items() if k != "train"}
                assert changed <= RESUMABLE, changed
                (existing / "recipe.json").write_text(runs.recipe_text(runs.Recipe.from_dict(own)))
                pristine = snapshot(existing)
    assert outcomes[0] > 0 and outcomes[2] > 100, outcomes  # both paths exercised


@pytest.mark.parametrize("bad", ['task = "toy-comm"\n[train\n', "\x00\x01", "[train]\nppo = 3\n"])
def test_unparseable_recipe_files_are_one_line(tmp_path, capsys, bad):
    (tmp_path / "r.toml").write_text(bad)
    rc = cli.main(["train", "--config", str(tmp_path / "r.toml"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and not (tmp_path / "o").exists(), err
