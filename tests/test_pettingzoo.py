"""The PettingZoo Parallel adapter: PettingZoo's own API and seed tests, and what the dicts mean;
the README's PettingZoo / JaxMARL snippets."""

import pathlib
import re

import gymnasium
import jax
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import magic_mj
from magic_mj.pettingzoo import MagicMJParallelEnv, parallel_env

# Short episodes, so the API test sees episodes end (truncation) and agents leave within few cycles.
# pursuit-5 is configured as in the README snippet, which then reuses its compiled step.
OVERRIDES = {
    "soccer-3v2": {"max_steps": 6},
    "soccer-4v3": {"max_steps": 6},
    "pursuit-5": {"kind": "discrete", "max_steps": 20},
    "grid-pp-easy": {},  # 20 steps
}
# soccer-4v3 (one more compile of the same soccer code) only in the slow suite.
TASKS = tuple(pytest.param(t, marks=pytest.mark.slow) if t == "soccer-4v3" else t for t in OVERRIDES)
N_AGENTS = {"soccer-3v2": 3, "soccer-4v3": 4, "pursuit-5": 5, "grid-pp-easy": 3}


@pytest.fixture(scope="module")
def envs():
    """One magic_mj Env per task, shared by every adapter in this module (one compile per task)."""
    return {t: magic_mj.make(t, **o) for t, o in OVERRIDES.items()}


@pytest.mark.parametrize("task", TASKS)
def test_pettingzoo_api_and_seed_tests_pass(envs, task):
    env = MagicMJParallelEnv(envs[task])
    parallel_api_test(env, num_cycles=2 * env.env.max_steps)
    parallel_seed_test(lambda: MagicMJParallelEnv(envs[task]))
    # Only the real agents: soccer-3v2's fourth (padding) row is not an agent.
    assert env.possible_agents == [f"agent_{i}" for i in range(N_AGENTS[task])]


@pytest.mark.parametrize("task", TASKS)
def test_episode_truncates_together_and_agents_leave(envs, task):
    env = MagicMJParallelEnv(envs[task])
    obs, infos = env.reset(seed=3)
    for i, a in enumerate(env.agents):
        env.action_space(a).seed(i)
    assert set(obs) == set(env.possible_agents) and all(infos[a]["alive"] for a in env.agents)
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    steps = 0
    while env.agents:
        live = list(env.agents)
        obs, rew, term, trunc, infos = env.step({a: env.action_space(a).sample() for a in live})
        steps += 1
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(infos) == set(live)
    # Random play neither scores nor gathers every predator on the prey in these short episodes: the
    # time limit ends it, reported as truncation, not termination, with the episode's metrics.
    assert steps == envs[task].max_steps
    assert all(trunc.values()) and not any(term.values())
    assert infos["agent_0"]["metrics"]["steps_taken"] == steps
    with pytest.raises(ValueError, match="call reset"):
        env.step({})


def test_observations_are_the_env_rows_and_seeds_reproduce(envs):
    base = envs["soccer-3v2"]
    env = MagicMJParallelEnv(base)
    obs, _ = env.reset(seed=7)
    _, k = jax.random.split(jax.random.key(7))
    rows = np.asarray(base.reset(k).obs)
    assert rows.shape[0] == 4  # padded to the 4v3 team size
    for i in range(3):
        np.testing.assert_array_equal(obs[f"agent_{i}"], rows[i])
    again, _ = env.reset(seed=7)
    other, _ = env.reset(seed=8)
    np.testing.assert_array_equal(again["agent_0"], obs["agent_0"])
    assert not np.array_equal(other["agent_0"], obs["agent_0"])


def test_termination_when_the_rules_end_the_episode():
    # toy-comm ends (success) once every agent announces the team's majority bit (obs[1] = bit 1).
    env = parallel_env("toy-comm")
    assert isinstance(env.action_space("agent_0"), gymnasium.spaces.Discrete)
    obs, _ = env.reset(seed=0)
    bits = [int(o[1] > 0.5) for o in obs.values()]
    majority = int(2 * sum(bits) >= len(bits))
    _, rew, term, trunc, infos = env.step(dict.fromkeys(env.possible_agents, majority))
    assert all(term.values()) and not any(trunc.values()) and env.agents == []
    assert infos["agent_0"]["metrics"]["success"] == 1.0
    assert all(r == 0.0 for r in rew.values())


def test_continuous_actions_are_a_box_of_wheel_speeds():
    env = parallel_env("toy-continuous")
    space = env.action_space("agent_0")
    assert isinstance(space, gymnasium.spaces.Box) and space.shape == (1,)
    obs, _ = env.reset(seed=0)
    _, rew, *_ = env.step({a: np.array([o[0]], np.float32) for a, o in obs.items()})
    assert set(rew) == set(env.possible_agents)
    soccer = magic_mj.make("soccer-3v2", kind="continuous")
    box = MagicMJParallelEnv(soccer).action_space("agent_0")
    assert isinstance(box, gymnasium.spaces.Box) and box.shape == (2,)
    assert box.high[0] == soccer.action_spec.high > 0


def test_bad_actions_get_a_clear_error(envs):
    env = MagicMJParallelEnv(envs["grid-pp-easy"])
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"missing \['agent_2'\]"):
        env.step({"agent_0": 0, "agent_1": 0})
    with pytest.raises(ValueError, match="unknown"):
        env.step({"agent_0": 0, "agent_1": 0, "agent_2": 0, "agent_9": 0})
    with pytest.raises(ValueError, match="render_mode"):
        MagicMJParallelEnv(envs["soccer-3v2"], render_mode="human")
    with pytest.raises(ValueError, match="no robot scene"):
        MagicMJParallelEnv(envs["grid-pp-easy"], render_mode="rgb_array")


def test_render_returns_the_arena_as_rgb(envs):
    env = MagicMJParallelEnv(envs["pursuit-5"], render_mode="rgb_array", render_size=(160, 120))
    env.reset(seed=1)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    # Not a blank image: the arena floor, walls and robots give many distinct colours.
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20
    env.close()
    assert MagicMJParallelEnv(envs["pursuit-5"]).render() is None


def test_readme_snippets_run():
    """The README's "Using it from PettingZoo / JaxMARL" code blocks run as written."""
    text = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("## Using it from PettingZoo / JaxMARL", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 2
    pz, jm = {}, {}
    exec(blocks[0], pz)
    assert pz["env"].agents == [] and pz["frame"].shape == (480, 640, 3)
    assert set(pz["truncations"]) | set(pz["terminations"]) == set(pz["env"].possible_agents)
    exec(blocks[1], jm)
    assert jm["obs"]["agent_0"].shape == (64, 29) and jm["dones"]["__all__"].shape == (64,)


@pytest.mark.parametrize(
    "bad, shown", [(1.7, "1.7"), (2.5, "2.5"), (float("nan"), "nan"), (99, "99"), (-1, "-1")]
)
def test_discrete_actions_that_are_not_indices_are_refused_by_value(envs, bad, shown):
    env = MagicMJParallelEnv(envs["grid-pp-easy"])
    env.reset(seed=0)
    with pytest.raises(
        ValueError, match=rf"action of agent_1 is {re.escape(shown)}.*integers in \[0, 5\)"
    ) as e:
        env.step({"agent_0": 0, "agent_1": bad, "agent_2": 0})
    assert "2147483648" not in str(e.value)
    # an integral float is an index, as numpy's sampling may give
    env.step({"agent_0": 0, "agent_1": 2.0, "agent_2": np.int64(4)})


def test_readme_pettingzoo_snippet_runs_headless_with_mujoco_gl_unset(tmp_path):
    """The README's PettingZoo block, as written, in a fresh Python without MUJOCO_GL or a display:
    the adapter picks the headless backend itself (issue 37, D7)."""
    import os
    import subprocess
    import sys

    text = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    section = text.split("## Using it from PettingZoo / JaxMARL", 1)[1].split("\n## ", 1)[0]
    block = re.findall(r"```python\n(.*?)```", section, flags=re.S)[0]
    script = tmp_path / "snippet.py"
    script.write_text(
        block
        + "\nimport os\nassert frame.shape == (480, 640, 3) and frame.any()\nprint(os.environ['MUJOCO_GL'])\n"
    )
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
    }
    env["JAX_PLATFORMS"] = "cpu"
    # the tests' compilation cache (conftest), so the snippet's compile is read back, not redone
    env["JAX_COMPILATION_CACHE_DIR"] = os.environ["MAGIC_MJ_JAX_CACHE"]
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0.5"
    root = pathlib.Path(__file__).resolve().parents[1]
    env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [env.get("PYTHONPATH")])])
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip().splitlines()[-1] == "egl"
