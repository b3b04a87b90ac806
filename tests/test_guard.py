"""The non-finite guard everywhere (issue 13 item 8, D-192).

A NaN observation, centralized state or action, or parameters that
overflow, stop training like a NaN reward: exit 1, the quantity, the
training step, the agent and the kept checkpoint; a NaN in the evaluation
environment names the training step and the evaluation.
"""

import numpy as np
import pytest
from gymnasium import spaces

from tests.product_game import ProductGame
from vm3ac_ref import cli
from vm3ac_ref import run as R
from vm3ac_ref import train as T
from vm3ac_ref.algorithms import resolve_config
from vm3ac_ref.envs.adapter import ArrayEnv
from vm3ac_ref.io import from_json_array, read_npz

PRODUCT = "tests.product_game:parallel_env"
TINY = {"hidden": "8", "batch_size": 8, "buffer_size": 1000, "warmup_steps": 2}
# Checkpoints every 3 steps and an 8th step that goes wrong: step 6 is the last good one.
OVER = {"checkpoint_every": 3, "eval_every": 1000, "eval_episodes": 1, "total_steps": 20}


class BadGame(ProductGame):
    """A 3-step product game whose ``bad_obs_at``-th step (or reset) returns a non-finite value.

    ``what``: ``"obs"`` (agent ``bad_agent``'s observation), ``"state"`` (the
    centralized state entry 1) or ``"reset"`` (agent ``bad_agent``'s
    observation at the ``bad_obs_at``-th reset).
    """

    def __init__(self, what="obs", bad_obs_at=8, bad_agent=1, value=float("nan")):
        super().__init__(horizon=3)
        self.what, self.bad_at, self.bad_i, self.value = what, bad_obs_at, bad_agent, value
        self.resets = 0
        self.poisoned = False
        self.state_space = spaces.Box(-np.inf, np.inf, shape=(3,))  # x = state() (D-57)

    def _poison(self, obs):
        obs[self.possible_agents[self.bad_i]] = np.full(1, self.value)
        return obs

    def reset(self, seed=None, options=None):
        obs, infos = super().reset(seed, options)
        self.resets += 1
        self.poisoned = False
        if self.what == "reset" and self.resets == self.bad_at:
            obs = self._poison(obs)
        return obs, infos

    def step(self, actions):
        obs, rew, terms, truncs, infos = super().step(actions)
        self.poisoned = self.what == "state" and self.steps_taken == self.bad_at
        if self.what == "obs" and self.steps_taken == self.bad_at:
            obs = self._poison(obs)
        return obs, rew, terms, truncs, infos

    def state(self):
        x = np.ones(3)
        if self.poisoned:
            x[1] = self.value
        return x


def bad_obs_game():
    """``module:attr`` factory for the CLI tests: a NaN observation of agent_1 at step 8."""
    return BadGame("obs")


def train_bad(tmp_path, what, bad_at=8, **over):
    """Train with a bad training environment (and a good evaluation one); the error message."""
    envs = iter([ArrayEnv(BadGame(what, bad_at)), ArrayEnv(BadGame(what, 10**9))])
    cfg = resolve_config(PRODUCT, "vm3ac", {**TINY, **OVER, **over})
    with pytest.raises(FloatingPointError) as err:
        T.train(cfg, tmp_path / "r", lambda config: next(envs))
    return str(err.value)


def checkpoint_step(run_dir):
    return from_json_array(read_npz(run_dir / R.CHECKPOINT)["meta"])["step"]


@pytest.mark.parametrize(
    ("what", "bad_at", "expected"),
    [
        ("obs", 8, "non-finite observation at step 8, agent 'agent_1'"),
        ("state", 8, "non-finite centralized input x at step 8, entry (index (1,))"),
        ("reset", 3, "non-finite observation at step 6, agent 'agent_1'"),  # 3rd episode's reset
    ],
)
def test_a_non_finite_observation_or_state_stops_training_like_a_reward(
    tmp_path, what, bad_at, expected
):
    msg = train_bad(tmp_path, what, bad_at)
    assert expected in msg
    assert "expected finite values" not in msg and "np.int64" not in msg
    assert "last good checkpoint (step 6)" in msg and checkpoint_step(tmp_path / "r") == 6


def test_an_infinite_observation_is_caught_too(tmp_path):
    envs = iter([ArrayEnv(BadGame("obs", 8, value=np.inf)), ArrayEnv(BadGame("obs", 10**9))])
    cfg = resolve_config(PRODUCT, "vm3ac", {**TINY, **OVER})
    with pytest.raises(
        FloatingPointError, match="non-finite observation at step 8, agent 'agent_1'"
    ):
        T.train(cfg, tmp_path / "r", lambda config: next(envs))


def test_a_nan_observation_exits_1_on_the_command_line(tmp_path, capsys):
    sets = [f"{k}={v}" for k, v in {**TINY, **OVER}.items()]
    args = ["train", "--env", "tests.test_guard:bad_obs_game", "--out", str(tmp_path / "r")]
    assert cli.main([*args, "--quiet", "--set", *sets]) == cli.EXIT_STOPPED
    err = capsys.readouterr().err
    assert "non-finite observation at step 8, agent 'agent_1'" in err
    assert "last good checkpoint (step 6)" in err and len(err.strip().splitlines()) == 1


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning")  # numpy says so, then goes on
@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
def test_overflowing_parameters_stop_training_naming_step_agent_and_checkpoint(tmp_path, capsys):
    """lr = 1e300: the parameters overflow after the first updates; exit 1, not a config error."""
    out = tmp_path / "r"
    sets = ["hidden=8", "batch_size=8", "warmup_steps=2", "lr=1e300", "checkpoint_every=2"]
    sets.append("dtype=float64")  # float32 cannot even hold lr
    args = ["train", "--env", "cn3", "--steps", "40", "--out", str(out), "--quiet", "--set", *sets]
    assert cli.main(args) == cli.EXIT_STOPPED
    err = capsys.readouterr().err
    assert "non-finite" in err and "at step " in err and "agent " in err
    assert "last good checkpoint (step" in err and "np.int64" not in err
    assert "expected finite values" not in err


def test_a_nan_action_is_named_as_an_action(tmp_path, monkeypatch):
    real = T.choose_action

    def nan_at_step_5(run, obs):
        action, drawn = real(run, obs)
        if run.step == 4:
            action = action.copy()
            action[0, 0] = np.nan
        return action, drawn

    monkeypatch.setattr(T, "choose_action", nan_at_step_5)
    cfg = resolve_config(PRODUCT, "vm3ac", {**TINY, **OVER})
    with pytest.raises(FloatingPointError, match="non-finite action at step 5, agent 'agent_0'"):
        T.train(cfg, tmp_path / "r", lambda config: ArrayEnv(ProductGame(horizon=3)))


def test_a_nan_in_the_evaluation_names_the_training_step_and_the_evaluation(tmp_path):
    # the evaluation env's 8th step is bad: 1 episode x 2 actions x 3 steps at step 0, then at 10
    envs = iter([ArrayEnv(ProductGame(horizon=3)), ArrayEnv(BadGame("obs", 8))])
    cfg = resolve_config(PRODUCT, "vm3ac", {**TINY, **OVER, "eval_every": 10})
    with pytest.raises(FloatingPointError) as err:
        T.train(cfg, tmp_path / "r", lambda config: next(envs))
    msg = str(err.value)
    assert "in evaluation 1 at training step 10" in msg
    assert "non-finite observation in episode 1 of 1" in msg and "agent 'agent_1'" in msg
    assert "at step 2" not in msg  # the step inside the evaluation episode is not reported
    assert "last good checkpoint (step 9)" in msg
