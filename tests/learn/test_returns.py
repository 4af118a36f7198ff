"""Monte-Carlo returns and GAE against loop-based numpy references."""

import jax.numpy as jnp
import numpy as np
import pytest

from magic_mj.learn import returns as R

T, B, A = 13, 3, 4


def _batch(seed, p_done=0.25):
    rng = np.random.default_rng(seed)
    reward = rng.normal(size=(T, B, A)).astype(np.float32)
    value = rng.normal(size=(T, B, A)).astype(np.float32)
    end = rng.random((T, B)) < p_done
    # Mix terminations, time-outs and steps that are both (a success on the last step).
    kind = rng.integers(0, 3, (T, B))
    terminated = end & (kind != 1)
    truncated = end & (kind != 0)
    alive = rng.random((T, B, A)) < 0.8
    return dict(
        reward=reward,
        value=value,
        terminated=terminated,
        truncated=truncated,
        alive=alive,
        last_value=rng.normal(size=(B, A)).astype(np.float32),
        trunc_value=rng.normal(size=(T, B, A)).astype(np.float32),
        agent_end=rng.random((T, B, A)) < 0.1,
    )


def np_mc(d, gamma, mean_ratio, truncation, cut, use_agent_end):
    """The reference's backward loop (`trainer.py::compute_grad`), one env at a time."""
    ret = np.zeros((T, B, A))
    valid = np.zeros((T, B), bool)
    for b in range(B):
        start = d["last_value"][b] if cut == "bootstrap" else np.zeros(A)
        coop, ncoop, ended = start.copy(), start.copy(), False
        for t in reversed(range(T)):
            term, trunc = d["terminated"][t, b], d["truncated"][t, b]
            ep_mask = 0.0 if (term or trunc) else 1.0
            mini = 1.0 - d["agent_end"][t, b] if use_agent_end else np.ones(A)
            boot = d["trunc_value"][t, b] if (truncation == "bootstrap" and trunc and not term) else 0.0
            r = d["reward"][t, b]
            coop = r + gamma * (coop * ep_mask + boot)
            ncoop = r + gamma * (ncoop * ep_mask * mini + boot)
            alive = d["alive"][t, b]
            team = (coop * alive).sum() / max(alive.sum(), 1)
            ret[t, b] = mean_ratio * team + (1 - mean_ratio) * ncoop
            ended = ended or term or trunc
            valid[t, b] = True if cut == "bootstrap" else ended
    return ret, valid


def np_gae(d, gamma, lam, truncation, cut):
    adv = np.zeros((T, B, A))
    valid = np.ones((T, B), bool)
    for b in range(B):
        nxt, ended = np.zeros(A), False
        for t in reversed(range(T)):
            term, trunc = d["terminated"][t, b], d["truncated"][t, b]
            done, time_out = term or trunc, trunc and not term
            if not done:
                if t + 1 < T:
                    nv = d["value"][t + 1, b]
                else:
                    nv = d["last_value"][b] if cut == "bootstrap" else np.zeros(A)
            elif time_out and truncation == "bootstrap":
                nv = d["trunc_value"][t, b]
            else:
                nv = np.zeros(A)
            delta = d["reward"][t, b] + gamma * nv - d["value"][t, b]
            if time_out and truncation == "drop":
                delta = np.zeros(A)
                valid[t, b] = False
            nxt = delta + gamma * lam * (0.0 if done else 1.0) * nxt
            adv[t, b] = nxt
            ended = ended or done
            if cut == "mask" and not ended:
                valid[t, b] = False
    return adv, adv + d["value"], valid


def _jnp(d):
    return {k: jnp.asarray(v) for k, v in d.items()}


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize(
    "gamma,mean_ratio,truncation,cut,agent_end",
    [
        (1.0, 0.0, "terminal", "bootstrap", False),  # MAGIC's setting
        (1.0, 1.0, "terminal", "bootstrap", False),  # team mean (the baselines' default)
        (0.9, 0.3, "bootstrap", "bootstrap", True),
        (0.95, 0.5, "terminal", "mask", True),
        (1.0, 0.0, "bootstrap", "mask", False),
    ],
)
def test_mc_returns_match_reference_loop(seed, gamma, mean_ratio, truncation, cut, agent_end):
    d = _batch(seed)
    j = _jnp(d)
    ret, valid = R.mc_returns(
        j["reward"], j["terminated"], j["truncated"], j["alive"], j["last_value"],
        gamma=gamma, mean_ratio=mean_ratio, truncation=truncation, trunc_value=j["trunc_value"],
        agent_end=j["agent_end"] if agent_end else None, cut=cut,
    )  # fmt: skip
    want, want_valid = np_mc(d, gamma, mean_ratio, truncation, cut, agent_end)
    np.testing.assert_array_equal(np.asarray(valid), want_valid)
    m = want_valid[..., None].repeat(A, -1)
    np.testing.assert_allclose(np.asarray(ret)[m], want[m], rtol=1e-5, atol=1e-5)
    if cut == "mask":
        assert not want_valid.all(), "test batch should have an unfinished tail"


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("truncation", ["terminal", "bootstrap", "drop"])
@pytest.mark.parametrize("cut", ["bootstrap", "mask"])
def test_gae_matches_reference_loop(seed, truncation, cut):
    d = _batch(seed)
    j = _jnp(d)
    adv, target, valid = R.gae(
        j["reward"], j["value"], j["terminated"], j["truncated"], j["last_value"],
        gamma=0.97, lam=0.9, truncation=truncation, trunc_value=j["trunc_value"], cut=cut,
    )  # fmt: skip
    want_adv, want_target, want_valid = np_gae(d, 0.97, 0.9, truncation, cut)
    np.testing.assert_array_equal(np.asarray(valid), want_valid)
    m = want_valid[..., None].repeat(A, -1)
    np.testing.assert_allclose(np.asarray(adv)[m], want_adv[m], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(target)[m], want_target[m], rtol=1e-5, atol=1e-5)


def test_mc_returns_by_hand():
    r = jnp.array([1.0, 2.0, 3.0])[:, None, None]
    no = jnp.zeros((3, 1), bool)
    alive = jnp.ones((3, 1, 1), bool)
    last = jnp.array([[10.0]])
    ret, _ = R.mc_returns(r, no, no, alive, last)
    np.testing.assert_allclose(ret[:, 0, 0], [16.0, 15.0, 13.0])
    ended = no.at[1, 0].set(True)
    ret, _ = R.mc_returns(r, ended, no, alive, last)  # terminal at t=1: nothing flows back from t=2
    np.testing.assert_allclose(ret[:, 0, 0], [3.0, 2.0, 13.0])
    ret, _ = R.mc_returns(
        r, no, ended, alive, last, truncation="bootstrap", trunc_value=jnp.full((3, 1, 1), 5.0)
    )
    np.testing.assert_allclose(ret[:, 0, 0], [8.0, 7.0, 13.0])  # time-out at t=1 bootstraps 5
    ret, _ = R.mc_returns(r, no, no, alive, last, gamma=0.5)
    np.testing.assert_allclose(ret[:, 0, 0], [1 + 0.5 * (2 + 0.5 * (3 + 5)), 2 + 0.5 * (3 + 5), 3 + 5])


def test_team_mean_ignores_dead_agents():
    r = jnp.array([[[1.0, 3.0, 100.0]]])  # [T=1, B=1, A=3], the third row is padding
    alive = jnp.array([[[True, True, False]]])
    no = jnp.zeros((1, 1), bool)
    ret, _ = R.mc_returns(r, no, no, alive, jnp.zeros((1, 3)), mean_ratio=1.0)
    np.testing.assert_allclose(ret[0, 0, :2], [2.0, 2.0])


@pytest.mark.parametrize("fn", ["mc", "gae"])
def test_no_leak_across_episode_boundary(fn):
    d = _batch(3, p_done=0.0)
    d["terminated"][5, :] = True  # every env's first episode ends at t=5
    other = {k: v.copy() for k, v in d.items()}
    other["reward"][6:] += 100.0  # change everything after the boundary
    other["value"][6:] -= 50.0
    other["last_value"] += 7.0
    other["trunc_value"][6:] += 3.0
    outs = []
    for batch in (d, other):
        j = _jnp(batch)
        if fn == "mc":
            out, _ = R.mc_returns(j["reward"], j["terminated"], j["truncated"], j["alive"], j["last_value"])
        else:
            out, _, _ = R.gae(
                j["reward"],
                j["value"],
                j["terminated"],
                j["truncated"],
                j["last_value"],
                trunc_value=j["trunc_value"],
            )
        outs.append(np.asarray(out))
    np.testing.assert_array_equal(outs[0][:6], outs[1][:6])
    assert np.abs(outs[0][6:] - outs[1][6:]).min() > 1.0  # the second episode did see the change


def test_mask_marks_only_the_unfinished_tail():
    done = jnp.array([0, 1, 0, 0, 1, 0, 0], bool)[:, None]
    np.testing.assert_array_equal(R.episode_ends_in_batch(done)[:, 0], [1, 1, 1, 1, 1, 0, 0])


def test_missing_inputs_and_bad_modes_raise():
    d = _jnp(_batch(0))
    args = (d["reward"], d["terminated"], d["truncated"], d["alive"])
    with pytest.raises(ValueError, match="last_value"):
        R.mc_returns(*args)
    with pytest.raises(ValueError, match="trunc_value"):
        R.mc_returns(*args, d["last_value"], truncation="bootstrap")
    with pytest.raises(ValueError, match="truncation"):
        R.mc_returns(*args, d["last_value"], truncation="drop")
    with pytest.raises(ValueError, match="cut"):
        R.gae(d["reward"], d["value"], d["terminated"], d["truncated"], d["last_value"], cut="tail")
    with pytest.raises(ValueError, match="trunc_value"):
        R.gae(d["reward"], d["value"], d["terminated"], d["truncated"], d["last_value"])


def _reference_compute_grad_returns(reward, episode_mask, mini_mask, gamma=1.0, mean_ratio=0.0):
    """`trainer.py::compute_grad`'s loop over one process's concatenated batch, as written there."""
    n = reward.shape[1]
    coop, ncoop, returns = np.zeros((len(reward), n)), np.zeros((len(reward), n)), np.zeros((len(reward), n))
    prev_coop = prev_ncoop = 0
    for i in reversed(range(len(reward))):
        coop[i] = reward[i] + gamma * prev_coop * episode_mask[i]
        ncoop[i] = reward[i] + gamma * prev_ncoop * episode_mask[i] * mini_mask[i]
        prev_coop, prev_ncoop = coop[i].copy(), ncoop[i].copy()
        returns[i] = mean_ratio * coop[i].mean() + (1 - mean_ratio) * ncoop[i]
    return returns


@pytest.mark.parametrize("mean_ratio", [0.0, 1.0])
def test_whole_episode_returns_are_the_reference_recursion(mean_ratio):
    # Two "processes" (envs) of whole episodes, lengths 4+3+2 and 5+4 (then 1 idle step); the last
    # step of an episode is a time-out or a termination; some agents complete (TJ's is_completed)
    # mid-episode, one of them on the episode's last step (where the reference keeps mini_mask 1).
    rng = np.random.default_rng(5)
    lengths = [(4, 3, 2), (5, 4)]
    t_len, n = 10, 3
    reward = rng.normal(size=(t_len, 2, n)).astype(np.float32)
    terminated, truncated = np.zeros((t_len, 2), bool), np.zeros((t_len, 2), bool)
    valid = np.zeros((t_len, 2), bool)
    completed = np.zeros((t_len, 2, n), bool)
    completed[1, 0, 2] = completed[5, 0, 0] = completed[3, 1, 1] = completed[8, 1, 2] = True
    for b, eps in enumerate(lengths):
        ends = np.cumsum(eps) - 1
        terminated[ends[::2], b] = True
        truncated[ends[1::2], b] = True
        valid[: ends[-1] + 1, b] = True
    reward[~valid] = 0.0
    alive = np.ones((t_len, 2, n), bool) & valid[..., None]
    ret, ok = R.mc_returns(
        jnp.asarray(reward), jnp.asarray(terminated), jnp.asarray(truncated), jnp.asarray(alive),
        mean_ratio=mean_ratio, agent_end=jnp.asarray(completed), cut="episodes",
    )  # fmt: skip
    np.testing.assert_array_equal(np.asarray(ok), valid)  # only the idle step is left out
    for b in range(2):
        m = valid[:, b]
        done = terminated[m, b] | truncated[m, b]
        episode_mask = np.where(done, 0.0, 1.0)[:, None].repeat(n, 1)
        mini_mask = np.where(
            done[:, None], 1.0, 1.0 - completed[m, b]
        )  # `if done: ... else: 1 - is_completed`
        want = _reference_compute_grad_returns(reward[m, b], episode_mask, mini_mask, mean_ratio=mean_ratio)
        np.testing.assert_allclose(np.asarray(ret)[m, b], want, rtol=1e-6, atol=1e-6)
    # The completion cuts an agent's own chain: agent 2 of env 0 completed at t=1 gets r[1] alone.
    if mean_ratio == 0.0:
        assert float(ret[1, 0, 2]) == pytest.approx(float(reward[1, 0, 2]))
