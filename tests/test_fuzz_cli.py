"""Fuzz `magic-mj train` with 200 random recipe mutations (issue 15).

Wrong types, out-of-range values, unknown keys, missing keys and nested tables where scalars go,
in a recipe file given to `train --config` (fresh output directory, an existing run, or
`--resume` of it). Every command must end with exit status 0, or 2 and one line on stderr; never a
traceback; and a refused command must leave an existing run directory byte for byte as it was.
Training itself is replaced by a stub (what would run is checked, nothing is trained), so the 200
commands take seconds.
"""

import copy
import dataclasses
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
    return {
        str(p.relative_to(d)): (p.read_bytes(), p.stat().st_mtime_ns) for p in d.rglob("*") if p.is_file()
    }


def test_200_mutated_recipes_end_in_rc_0_or_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(
        train_lib, "run_training", lambda *a, **k: {"updates": 0, "env_steps": 0, "env_sps": 0.0, "final": {}}
    )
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
                assert {k: v for k, v in own.items() if k != "train"} == {
                    k: v for k, v in now.items() if k != "train"
                }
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


# --- the committed recipes, mutated, validated in-process without compiling (issue 37) ----------

ROOT = pathlib.Path(__file__).resolve().parents[1]
COMMITTED = sorted(
    p
    for p in (ROOT / "train").glob("*.toml")
    if not p.name.startswith(("mt-", "meta-"))
    and "[[phase]]" not in p.read_text()  # pipelines: tests/learn/test_pipeline.py
)
HOSTILE = [float("nan"), float("inf"), -float("inf"), 10**12, 2**63, -(2**40), 1e308, -1e-300, 0, -1, 0.5, 1.5,
           True, "abc", "", None, [], {"x": 1}, [float("nan")], "inf", "NaN", 3]  # fmt: skip
CLI_KEYS = ("num_envs", "total_steps", "rollout_len", "seed", "lr", "entropy_coef", "gamma", "ppo.epochs",
            "ppo.num_minibatches", "ppo.clip_eps", "max_grad_norm", "teacher_coef", "checkpoint_every")  # fmt: skip
CLI_TEXT = ["inf", "-inf", "nan", "NaN", "Infinity", "1e400", "1000000000000", "-3", "0", "1.5", "2", "abc", "", "[1]",
            "null", "true", "1e-3", "9" * 30]  # fmt: skip
ONE_LINE_ERRORS = (ValueError, FileNotFoundError, OSError)  # what `magic-mj` turns into one line, rc 2


def _mutate_committed(rng: random.Random, d: dict) -> tuple[dict, list[str]]:
    """A committed recipe table with 1-3 hostile values, and 0-2 `--train-override` strings."""
    d = copy.deepcopy(d)
    for _ in range(rng.randint(1, 3)):
        kind = rng.random()
        if kind < 0.5:  # a value of the train table (what --num-envs, --lr, ... also set)
            table = _table(d, "train")
            key = rng.choice(CLI_KEYS)
            if "." in key:
                head, key = key.split(".")
                table = _table(table, head)
            table[key] = rng.choice(HOSTILE)
        elif kind < 0.7:  # a task or policy override
            table = _table(d, rng.choice(["task_overrides", "policy_overrides"]))
            key = rng.choice(list(table) + ["max_steps", "n_agents", "hid_size", "dr_mass", "bogus"])
            table[key] = rng.choice(HOSTILE)
        elif kind < 0.85:  # a top-level key
            d[rng.choice(["task", "method", "policy_preset", "init_from", "bogus", "train"])] = rng.choice(
                HOSTILE
            )
        else:
            path = rng.choice(list(paths(d)))
            parent = d
            for k in path[:-1]:
                parent = parent[k]
            parent.pop(path[-1], None)
    overrides = [f"{rng.choice(CLI_KEYS)}={rng.choice(CLI_TEXT)}" for _ in range(rng.choice([0, 0, 1, 2]))]
    return d, overrides


def _table(d: dict, key: str) -> dict:
    if not isinstance(d.get(key), dict):
        d[key] = {}
    return d[key]


def _validate(d: dict, overrides: list[str], out: pathlib.Path):
    """What `magic-mj train --config RECIPE --train-override ... --out OUT` checks before writing."""
    from magic_mj import rundir

    requested = rundir.merge(d, {"train": rundir.parse_train_overrides(overrides)} if overrides else {})
    return rundir.plan_training(requested, out)


def _strict_json(text: str):
    def refuse(name):
        raise AssertionError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_200_mutations_of_the_committed_recipes_are_accepted_or_refused_in_one_line(tmp_path):
    """>= 200 hostile mutations (types, signs, NaN/inf, huge values, unknown keys, CLI override
    strings) of every committed single-task recipe: each is a config the validation accepts (its
    recipe strict JSON, every number finite) or a one-line error of the kinds `magic-mj` reports
    with exit status 2; nothing is written either way. Validation only (no compile)."""
    import math

    tables = {p.name: runs.load_recipe_dict(p) for p in COMMITTED}
    rng = random.Random(37)
    accepted, refused, messages = 0, 0, set()
    for i in range(240):
        name = rng.choice(sorted(tables))
        d, overrides = _mutate_committed(rng, tables[name])
        out = tmp_path / f"run{i}"
        try:
            plan = _validate(d, overrides, out)
        except ONE_LINE_ERRORS as e:
            text = str(e)
            assert text and "\n" not in text.strip() and "Traceback" not in text, (name, d, overrides, text)
            refused += 1
            messages.add(text.split(":")[0])
        else:
            accepted += 1
            recipe = _strict_json(runs.recipe_text(plan.experiment.recipe))
            cfg = plan.experiment.recipe.train
            assert all(math.isfinite(v) for v in _numbers(recipe)), recipe
            values = [dataclasses.asdict(cfg), dict(plan.experiment.recipe.task_overrides),
                      dict(plan.experiment.recipe.policy_overrides)]  # fmt: skip
            assert all(math.isfinite(v) for v in _numbers(values)), values  # not only as JSON writes them
            assert 1 <= cfg.num_envs <= 2**24 and cfg.num_envs * cfg.rollout_len < 2**31
        assert not out.exists(), f"case {i} ({name}) wrote {out}"
    assert refused + accepted >= 200 and accepted >= 20 and refused >= 100, (accepted, refused)
    assert len(messages) >= 5, messages  # refused for many reasons, not one
    assert list(tmp_path.iterdir()) == []


def _numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list | tuple):
        for v in obj:
            yield from _numbers(v)
    elif isinstance(obj, float):
        yield obj


def test_accepted_mutations_train_one_update_at_toy_scale(tmp_path, capsys):
    """Two mutations of the toy recipe that the validation accepts really train (one update each,
    through `magic-mj train`), and end as they promise: rc 0, strict JSON, finite metrics."""
    rng = random.Random(3715)
    ran = 0
    while ran < 2:
        d = mutate(rng)
        try:
            plan = _validate(d, [], tmp_path / "probe")
        except ONE_LINE_ERRORS:
            continue
        cfg = plan.experiment.recipe.train
        if (
            cfg.learner != "ppo"
            or plan.experiment.recipe.task != "toy-comm"
            or cfg.num_envs > 16
            or cfg.rollout_len > 16
        ):
            continue  # toy scale only, and one compile shape per learner family
        d.setdefault("train", {})["total_steps"] = cfg.num_envs * cfg.rollout_len  # one update
        path = tmp_path / f"accepted{ran}.json"
        path.write_text(json.dumps(d))
        out = tmp_path / f"run{ran}"
        capsys.readouterr()
        rc = cli.main(["train", "--config", str(path), "--out", str(out), "--no-progress"])
        captured = capsys.readouterr()
        assert rc == 0, captured.err
        line = _strict_json(captured.out.strip().splitlines()[-1])
        assert line["updates"] == 1 and line["env_steps"] >= cfg.num_envs * cfg.rollout_len
        _strict_json((out / "summary.json").read_text())
        ran += 1
