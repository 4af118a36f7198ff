"""The dm_env adapter, checked by dm_env's own conformance mixin on physics-free tasks (each
action sequence crosses several episode ends), plus the team's rows, step types and bad input."""

import dm_env
import numpy as np
import pytest
from absl.testing import absltest
from dm_env import test_utils

import magic_mj
from magic_mj.interop.dmenv import MagicMJDmEnv, environment


class ToyDiscreteConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return environment("toy-comm", seed=0)

    def make_action_sequence(self):
        for i in range(30):  # 4-step episodes: seven ends
            yield np.full(self.environment.action_spec().shape, i % 2, np.int32)


class ToyContinuousConformance(test_utils.EnvironmentTestMixin, absltest.TestCase):
    def make_object_under_test(self):
        return environment("toy-continuous", seed=0)

    def make_action_sequence(self):
        for i in range(30):
            yield np.full(self.environment.action_spec().shape, 0.5 - (i % 3) * 0.5, np.float32)


def test_episodes_end_as_termination_or_truncation_and_restart_after_last():
    env = environment("toy-comm", seed=3)
    ts = env.reset()
    assert ts.first() and ts.observation.shape == (3, 3) and ts.observation.dtype == np.float32
    kinds = []
    for _ in range(12):
        ts = env.step(np.zeros(3, np.int32))
        if ts.last():
            kinds.append(float(ts.discount))
            assert env.last_metrics is not None and "success" in env.last_metrics
            assert env.step(np.zeros(3, np.int32)).first()  # the step after LAST starts a new episode
    assert kinds and set(kinds) <= {0.0, 1.0}


def test_seeds_reproduce_and_differ():
    a, b, c = (environment("toy-comm", seed=s).reset().observation for s in (1, 1, 2))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_soccer_exposes_the_three_attackers_not_the_padding_row():
    env = environment("soccer-3v2", seed=0)
    n_pad = env.env.n_agents
    assert (
        n_pad == 4
        and env.action_spec().shape == (3, 2)
        and env.observation_spec().shape == (3, env.env.obs_size)
    )
    np.testing.assert_array_equal(env.action_spec().maximum, env.env.action_spec.high)  # wheel speeds, rad/s
    d = environment("soccer-3v2", seed=0, kind="discrete")
    assert d.action_spec().shape == (3,) and d.action_spec().maximum == d.env.action_spec.n_actions - 1


@pytest.mark.parametrize("bad, words", [(np.zeros(4, np.int32), "shape"), (np.array([0.0, np.nan, 1.0]), "integers"),
                                        (np.array([0, 7, 1]), "must lie in")])  # fmt: skip
def test_bad_actions_raise_a_named_error(bad, words):
    env = environment("toy-comm", seed=0)
    env.reset()
    with pytest.raises(ValueError, match=words):
        env.step(bad)


def test_wraps_only_magic_mj_envs():
    with pytest.raises(ValueError, match="magic_mj Env"):
        MagicMJDmEnv(object())
    assert isinstance(environment("toy-comm", seed=0), dm_env.Environment)
    assert isinstance(magic_mj.make("toy-comm"), magic_mj.tasks.base.Env)
