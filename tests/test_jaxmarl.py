"""The JaxMARL adapter: jit + vmap over 64 envs under JaxMARL's own LogWrapper, auto-reset, spaces,
a soccer check, and JaxMARL's IPPO (eval/peer_ippo.py) running through it."""

import importlib.util
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxmarl.environments import spaces
from jaxmarl.wrappers.baselines import LogWrapper

import magic_mj
from magic_mj import actions, robot
from magic_mj.jaxmarl import MagicMJEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]
N_ENVS = 64
STEPS = 45  # > 2 episodes of grid-pp-easy (20 steps) in every env


def _random_actions(env, key, n):
    keys = jax.random.split(key, len(env.agents))
    return {
        a: jax.vmap(env.action_space(a).sample)(jax.random.split(k, n))
        for a, k in zip(env.agents, keys, strict=True)
    }


@pytest.fixture(scope="module")
def grid_rollout():
    """64 grid-pp-easy envs under LogWrapper, random actions, jitted scan of vmapped steps."""
    env = LogWrapper(MagicMJEnv("grid-pp-easy"))
    obs0, state0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), N_ENVS))

    def body(carry, key):
        obs, state = carry
        k_act, k_step = jax.random.split(key)
        acts = _random_actions(env, k_act, N_ENVS)
        obs, state, rew, dones, info = jax.vmap(env.step)(jax.random.split(k_step, N_ENVS), state, acts)
        return (obs, state), (rew, dones, info, state.env_state.step)

    run = jax.jit(lambda c, ks: jax.lax.scan(body, c, ks))
    _, out = run((obs0, state0), jax.random.split(jax.random.key(1), STEPS))
    return env, obs0, jax.device_get(out)


def test_jit_vmap_64_envs_under_jaxmarl_logwrapper(grid_rollout):
    env, obs0, (rew, dones, info, step) = grid_rollout
    assert env.agents == ["agent_0", "agent_1", "agent_2"]
    assert env.agent_classes == {"predators": env.agents}
    assert obs0["agent_0"].shape == (N_ENVS, 29)
    assert dones["__all__"].shape == (STEPS, N_ENVS) and rew["agent_1"].shape == (STEPS, N_ENVS)
    # Random predators rarely all reach the prey in 20 steps: most episodes end on the time limit,
    # reported as truncated (not terminated) in infos; dones merge the two as JaxMARL's do.
    all_done = dones["__all__"]
    assert all_done.sum() >= 2 * N_ENVS
    trunc, term = info["truncated"][..., 0], info["terminated"][..., 0]
    np.testing.assert_array_equal(all_done, trunc | term)
    assert trunc.sum() > term.sum() and not np.any(trunc & term)
    # Auto-reset: the step counter restarts where an episode ended and counts on elsewhere.
    assert np.all(step[all_done] == 0) and np.all(step[~all_done] > 0)
    # LogWrapper's episode return is the sum of the env's rewards; its length is the env's steps_taken.
    ended = info["returned_episode"][..., 0]
    np.testing.assert_array_equal(ended, all_done)
    np.testing.assert_allclose(
        info["returned_episode_lengths"][..., 0][ended], info["episode/steps_taken"][..., 0][ended]
    )
    first_end = np.argmax(all_done, axis=0)  # the first episode of each env
    ret0 = np.array([rew["agent_0"][: t + 1, e].sum() for e, t in enumerate(first_end)])
    np.testing.assert_allclose(
        info["returned_episode_returns"][first_end, np.arange(N_ENVS), 0], ret0, rtol=1e-5
    )
    # `episode/<metric>` is 0 except where an episode ended.
    assert np.all(info["episode/steps_taken"][~all_done] == 0)


def test_spaces_are_jaxmarl_spaces():
    env = MagicMJEnv("grid-pp-easy")
    assert isinstance(env.action_space("agent_0"), spaces.Discrete) and env.action_space("agent_0").n == 5
    assert isinstance(env.observation_space("agent_0"), spaces.Box)
    assert env.observation_space("agent_0").shape == (29,)
    cont = MagicMJEnv("toy-continuous")
    box = cont.action_space("agent_0")
    assert isinstance(box, spaces.Box) and box.shape == (1,) and (box.low, box.high) == (-1.0, 1.0)
    _, state = cont.reset(jax.random.key(0))
    avail = cont.get_avail_actions(state)
    assert env.get_avail_actions(env.reset(jax.random.key(0))[1])["agent_0"].shape == (5,)
    assert set(avail) == set(cont.agents)


def test_bad_actions_get_a_clear_error():
    env = MagicMJEnv("grid-pp-easy")
    _, state = env.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=r"missing \['agent_2'\]"):
        env.step(jax.random.key(1), state, {"agent_0": 0, "agent_1": 0})
    with pytest.raises(ValueError, match="has shape"):
        env.step(jax.random.key(1), state, {a: jnp.zeros(3, jnp.int32) for a in env.agents})
    with pytest.raises(ValueError, match="overrides"):
        MagicMJEnv(magic_mj.make("grid-pp-easy"), max_steps=3)


def test_soccer_through_the_adapter_matches_the_env():
    """2 soccer envs: obs are the env's own rows, each agent's action drives its own robot
    (padding row idle), and the time limit auto-resets (max_steps=2)."""
    base = magic_mj.make("soccer-3v2", kind="discrete", max_steps=2)
    env = MagicMJEnv(base)
    assert env.agents == ["agent_0", "agent_1", "agent_2"] and env.agent_classes == {"attackers": env.agents}
    keys = jax.random.split(jax.random.key(0), 2)
    step = jax.jit(jax.vmap(env.step))
    obs, state = jax.jit(jax.vmap(env.reset))(keys)
    np.testing.assert_array_equal(obs["agent_2"], state.env_state.obs[:, 2])
    assert np.all(state.env_state.obs[:, 3] == 0)  # the padding row, not an agent
    prims = (1, 4, 7)  # a different wheel primitive per attacker
    acts = {
        a: jnp.full((2, 1), p, jnp.int32) for a, p in zip(env.agents, prims, strict=True)
    }  # IPPO's [1] per agent
    obs1, state1, rew1, dones1, _ = step(jax.random.split(jax.random.key(1), 2), state, acts)
    wheels = np.clip(
        actions.to_wheel_commands(base.config.action, jnp.array([*prims, 0])),
        -robot.MAX_WHEEL_SPEED,
        robot.MAX_WHEEL_SPEED,
    )
    np.testing.assert_allclose(state1.env_state.task.last_wheels[0, :3], wheels[:3], atol=1e-5)
    assert np.all(state1.env_state.task.last_wheels[:, 3] == 0)  # the padding row drives nothing
    np.testing.assert_array_equal(obs1["agent_0"], state1.env_state.obs[:, 0])
    np.testing.assert_array_equal(rew1["agent_1"], state1.env_state.reward[:, 1])
    assert not np.any(dones1["__all__"])
    _, state2, _, dones2, info2 = step(jax.random.split(jax.random.key(2), 2), state1, acts)
    assert np.all(dones2["__all__"]) and np.all(info2["truncated"]) and np.all(state2.step == 0)
    np.testing.assert_array_equal(info2["episode/steps_taken"], 2.0)


def test_jaxmarl_ippo_trains_through_the_adapter(tmp_path):
    """eval/peer_ippo.py end to end on toy-comm (tiny budget): writes its curve and summary."""
    spec = importlib.util.spec_from_file_location("peer_ippo", ROOT / "eval" / "peer_ippo.py")
    peer = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(peer)
    recipe = tmp_path / "toy.toml"
    recipe.write_text('task = "toy-comm"\nmethod = "nocomm"\n')
    out = tmp_path / "ippo"
    args = ["--recipe", str(recipe), "--total-steps", "4096", "--out", str(out), "--set", "NUM_STEPS=32"]
    assert peer.main(args) == 0
    lines = (out / "s0" / "metrics.csv").read_text().splitlines()
    assert lines[0].startswith("update,env_steps,episodes,success,steps_taken,return")
    assert len(lines) == 1 + 4096 // (16 * 32)
    last = dict(zip(lines[0].split(","), lines[-1].split(","), strict=True))
    assert int(last["env_steps"]) == 4096 and float(last["episodes"]) > 0
    assert 0.0 <= float(last["success"]) <= 1.0


def test_peer_table_averages_the_last_tenth_of_each_curve(tmp_path):
    """eval/peer_table.py on hand-made runs of both layouts: final = mean of the last 10% of updates."""
    spec = importlib.util.spec_from_file_location("peer_table", ROOT / "eval" / "peer_table.py")
    table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(table)
    summary = '{"env_steps": 40960, "train_s": 10.0, "compile_s": 5.0}'
    for run, ok in ((tmp_path / "toy-ippo" / "s0", 0.5), (tmp_path / "toy-nocomm-s0", 1.0)):
        run.mkdir(parents=True)
        rows = ["update,env_steps,success,steps_taken,return"]
        rows += [f"{u},{2048 * u},{ok if u > 18 else 0.0},{20 - u / 2},{-u}" for u in range(1, 21)]
        (run / "metrics.csv").write_text("\n".join(rows) + "\n")
        (run / "summary.json").write_text(summary)
    out = tmp_path / "peer"
    assert table.main(["--runs", str(tmp_path), "--out", str(out), "--tasks", "toy"]) == 0
    got = {r["learner"]: r for r in json.loads(out.with_suffix(".json").read_text())}
    assert set(got) == {"ippo", "nocomm"} and got["ippo"]["env_steps"] == 40960
    assert got["ippo"]["success"] == 0.5 and got["nocomm"]["success"] == 1.0  # updates 19 and 20
    assert got["nocomm"]["return"] == -19.5 and out.with_suffix(".png").stat().st_size > 0


def test_invalid_discrete_actions_are_flagged_and_made_safe():
    """Under jit an action cannot raise: 99, 1.7 or NaN become the task's safe action (stay, on
    the predator-prey grid) and `infos["invalid_actions"]` flags the agent (issue 37)."""
    env = MagicMJEnv("grid-pp-easy")
    _, state = env.reset(jax.random.key(0))
    step = jax.jit(env.step_env)
    bad = {"agent_0": jnp.asarray(99), "agent_1": jnp.asarray(1.7), "agent_2": jnp.asarray(jnp.nan)}
    _, after, _, _, infos = step(jax.random.key(1), state, bad)
    np.testing.assert_array_equal(np.asarray(infos["invalid_actions"]), [1.0, 1.0, 1.0])
    stay = {a: jnp.asarray(4) for a in env.agents}
    _, want, _, _, ok = step(jax.random.key(1), state, stay)
    np.testing.assert_array_equal(
        np.asarray(after.env_state.physics.predator_pos), np.asarray(want.env_state.physics.predator_pos)
    )
    np.testing.assert_array_equal(np.asarray(ok["invalid_actions"]), [0.0, 0.0, 0.0])
    _, _, _, _, mixed = step(jax.random.key(1), state, {**stay, "agent_1": jnp.asarray(2.0)})
    np.testing.assert_array_equal(np.asarray(mixed["invalid_actions"]), [0.0, 0.0, 0.0])
