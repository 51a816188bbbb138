"""Agents: interface, bandits on the paper scenario, save/load, config validation, train.py resume.

Fast: a short grid, a cached-reward copy of the (deterministic) paper scenario, tiny SB3 rollouts.
"""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import impc_gym  # noqa: F401
from agents import AGENT_NAMES, load_agent, make_agent
from agents.base import ActionMap
from impc_gym.envs.flight_time import CONTEXT_HIGH, CONTEXT_LOW, N_CONTEXT

SHORT_GRID = [0.5, 1.5, 3.0, 5.0, 10.0]
EPISODIC = ["epsilon_greedy", "ucb", "thompson", "linucb", "cem", "linear_gaussian", "contextual_gp"]
GRID_AGENTS = ["epsilon_greedy", "ucb", "thompson", "linucb"]


class FakeFlightEnv(gym.Env):
    """FlightTime-v0's spaces and attributes; a one-step episode whose reward comes from ``reward_fn``
    (default: a smooth function of t_o and the first feature), random features."""

    def __init__(self, reward_fn=None, normalize_action=False, t_o_range=(0.5, 10.0), contextual=True):
        self.observation_space = spaces.Box(CONTEXT_LOW, CONTEXT_HIGH, dtype=np.float32)
        self.t_o_low, self.t_o_high = t_o_range
        self.normalize_action = normalize_action
        self.action_space = (spaces.Box(-1.0, 1.0, (1,), np.float32) if normalize_action
                             else spaces.Box(np.float32(self.t_o_low), np.float32(self.t_o_high), (1,), np.float32))
        self.reward_fn = reward_fn or (lambda t_o, obs: -(abs(t_o - 2.0 - 0.5 * obs[0]) + 3.0))
        self.contextual = contextual
        self._obs = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self.contextual:
            self._obs = self.np_random.normal(size=N_CONTEXT).astype(np.float32)
            self._obs[9] = 1.0
        else:
            self._obs = np.zeros(N_CONTEXT, np.float32)
        return self._obs.copy(), {}

    def step(self, action):
        t_o = float(ActionMap(self.t_o_low, self.t_o_high, self.normalize_action).to_seconds(np.asarray(action).reshape(-1)[0]))
        r = float(self.reward_fn(t_o, self._obs))
        return self._obs.copy(), r, True, False, {"flight_time": -r, "t_o": t_o}


@pytest.fixture(scope="module")
def paper_sweep():
    """Reward of each SHORT_GRID t_o on the paper scenario (deterministic env: one flight each), on the
    paper's cascade read literally, whose flight time falls clearly with smaller t_o there."""
    env = gym.make("impc_gym/FlightTime-v0", controller_settings={"preset": "paper_literal"})
    rewards = {}
    for t in SHORT_GRID:
        env.reset(seed=0)
        rewards[t] = env.step(np.array([t]))[1]
    env.close()
    return rewards


def cached_env(sweep):
    table = dict(sweep)
    return FakeFlightEnv(reward_fn=lambda t_o, obs: table[min(table, key=lambda g: abs(g - t_o))], contextual=False)


def grid_index(t):
    return int(np.argmin([abs(g - t) for g in SHORT_GRID]))


def small_hp(name):
    if name in GRID_AGENTS:
        hp = {"grid": SHORT_GRID, "seed": 0}
        if name in ("linucb",):
            hp["n_standardize"] = 20
        return hp
    if name == "cem":
        return {"pop_size": 5, "seed": 0}
    if name == "linear_gaussian":
        return {"batch_size": 8, "n_standardize": 20, "seed": 0}
    if name == "contextual_gp":
        return {"n_initial": 4, "refit_every": 5, "t_o_points": 20, "n_standardize": 20, "seed": 0}
    if name == "ppo":
        return {"n_steps": 8, "batch_size": 8, "n_epochs": 1, "seed": 0}
    if name == "sac":
        return {"learning_starts": 4, "batch_size": 4, "seed": 0}
    raise KeyError(name)


# ---------------------------------------------------------------------------------------- interface
@pytest.mark.parametrize("name", EPISODIC)
@pytest.mark.parametrize("normalize", [False, True])
def test_interface_shapes_and_units(name, normalize):
    from stable_baselines3.common.evaluation import evaluate_policy

    env = FakeFlightEnv(normalize_action=normalize)
    env.reset(seed=1)
    rows = []
    agent = make_agent(name, **small_hp(name)).learn(env, 20, callback=rows.append)
    assert agent.num_steps == 20 and [r["step"] for r in rows] == list(range(1, 21))
    obs = np.random.default_rng(0).normal(size=(5, N_CONTEXT)).astype(np.float32)
    a1, state = agent.predict(obs[0])
    assert a1.shape == (1,) and state is None
    ab, _ = agent.predict(obs)
    assert ab.shape == (5, 1) and ab.dtype == np.float32
    assert np.all(env.action_space.low <= ab) and np.all(ab <= env.action_space.high)
    assert agent.action_map.normalized is normalize
    stochastic, _ = agent.predict(obs, deterministic=False)
    assert stochastic.shape == (5, 1)
    from stable_baselines3.common.monitor import Monitor

    mean, _ = evaluate_policy(agent, Monitor(env), n_eval_episodes=3)
    assert np.isfinite(mean)


def test_make_agent_knows_every_name():
    assert set(AGENT_NAMES) == {"epsilon_greedy", "ucb", "thompson", "linucb", "cem", "linear_gaussian", "contextual_gp",
                                "ppo", "sac"}
    with pytest.raises(ValueError, match="unknown agent"):
        make_agent("dqn")


def test_grid_outside_env_range_is_an_error():
    env = FakeFlightEnv(t_o_range=(1.0, 5.0))
    with pytest.raises(ValueError, match=r"outside the env's t_o range"):
        make_agent("ucb", grid=[0.5, 2.0]).learn(env, 1)


# ---------------------------------------------------------------------------------------- learning
@pytest.mark.parametrize("name", ["ucb", "thompson"])
def test_bandit_settles_on_best_t_o_of_paper_sweep(name, paper_sweep):
    best = max(paper_sweep, key=paper_sweep.get)
    agent = make_agent(name, grid=SHORT_GRID, seed=3)
    rows = []
    agent.learn(cached_env(paper_sweep), 300, callback=rows.append)
    greedy = float(agent.predict(np.zeros(N_CONTEXT))[0][0])
    assert abs(grid_index(greedy) - grid_index(best)) <= 1, (greedy, best, paper_sweep)
    late = [r["t_o"] for r in rows[-100:]]
    good = sum(abs(grid_index(t) - grid_index(best)) <= 1 for t in late)
    assert good >= 80, f"only {good} of the last 100 pulls within one grid step of {best}"


def test_ucb_short_run_on_real_env(paper_sweep):
    """The real env: after one round robin plus a few pulls the greedy arm is near the sweep's best."""
    env = gym.make("impc_gym/FlightTime-v0", controller_settings={"preset": "paper_literal"})
    env.reset(seed=0)
    agent = make_agent("ucb", grid=SHORT_GRID, seed=0).learn(env, 10)
    env.close()
    best = max(paper_sweep, key=paper_sweep.get)
    greedy = float(agent.predict(np.zeros(N_CONTEXT))[0][0])
    assert abs(grid_index(greedy) - grid_index(best)) <= 1
    assert agent.means[grid_index(best)] == pytest.approx(paper_sweep[best])


def test_linucb_uses_the_context():
    """Best t_o = 2 + 0.5 * obs[0]: LinUCB's greedy choice follows the first feature."""
    grid = [1.0, 2.0, 3.0]
    env = FakeFlightEnv(reward_fn=lambda t, o: -abs(t - (2.0 + 1.0 * np.sign(o[0]))))
    env.reset(seed=0)
    agent = make_agent("linucb", grid=grid, alpha=0.5, n_standardize=50, seed=0).learn(env, 300)
    obs = np.zeros((2, N_CONTEXT), np.float32)
    obs[:, 9] = 1.0
    obs[0, 0], obs[1, 0] = -2.0, 2.0
    a, _ = agent.predict(obs)
    assert a[0, 0] < a[1, 0]


def test_linucb_fitted_offline_with_full_information_follows_the_context_and_matches_pulling(tmp_path):
    """fit_offline on every arm's reward is the same regression as pulling every arm on every scenario."""
    grid = [1.0, 5.0]
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(60, N_CONTEXT))
    rewards = np.column_stack([-3.0 + obs[:, 0], -3.0 - obs[:, 0]]) + 0.1 * rng.normal(size=(60, 2))
    fitted = make_agent("linucb", grid=grid, alpha=0.0).fit_offline(obs, rewards)
    probe = np.zeros((2, N_CONTEXT))
    probe[0, 0], probe[1, 0] = 1.5, -1.5
    np.testing.assert_array_equal(fitted.predict(probe)[0].reshape(-1), [1.0, 5.0])

    pulled = make_agent("linucb", grid=grid, alpha=0.0)  # the same standardisation, then arm by arm
    pulled.std = fitted.std
    pulled.A = np.repeat(np.eye(N_CONTEXT + 1)[None], 2, axis=0)
    pulled.b = np.zeros((2, N_CONTEXT + 1))
    for o, r in zip(obs, rewards):
        for arm in range(2):
            pulled._observe(o, grid[arm], arm, r[arm])
    np.testing.assert_allclose(pulled.A, fitted.A, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(pulled.b, fitted.b, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(pulled.means, fitted.means, rtol=1e-12)

    fitted.save(tmp_path / "m.json")
    np.testing.assert_array_equal(load_agent(tmp_path / "m.json").predict(probe)[0], fitted.predict(probe)[0])
    with pytest.raises(ValueError, match="rewards"):
        make_agent("linucb", grid=grid).fit_offline(obs, rewards[:, :1])
    with pytest.raises(ValueError, match="finite"):
        make_agent("linucb", grid=grid).fit_offline(obs, np.full((60, 2), np.nan))


def test_cem_converges_on_a_quadratic():
    env = FakeFlightEnv(reward_fn=lambda t, o: -(t - 4.0) ** 2, contextual=False)
    env.reset(seed=0)
    agent = make_agent("cem", init_mean=7.0, pop_size=10, seed=0).learn(env, 150)
    assert abs(float(agent.predict(np.zeros(N_CONTEXT))[0][0]) - 4.0) < 0.5



@pytest.mark.parametrize("name, hp", [("cem", {"pop_size": 20}),
                                      ("linear_gaussian", {"batch_size": 100, "n_standardize": 50})])
def test_policy_search_reaches_a_best_t_o_at_the_range_bound(name, hp):
    """Reward falls by 0.3 per second of t_o under unit noise: the best t_o is the range's 0.5 s. A
    Gaussian refitted to its clipped draws would stall about a second above it (the draws clipped at
    0.5 s pull the mean up); refitted to its own draws it gets there."""
    noise = np.random.default_rng(5)
    env = FakeFlightEnv(reward_fn=lambda t_o, obs: -0.3 * t_o + noise.normal(), contextual=name == "linear_gaussian")
    env.reset(seed=0)
    agent = make_agent(name, seed=0, **hp).learn(env, 2000)
    assert float(agent.predict(np.zeros(N_CONTEXT))[0][0]) < 0.8


def test_linear_gaussian_follows_the_context():
    env = FakeFlightEnv()  # best t_o = 2 + 0.5 * obs[0]
    env.reset(seed=0)
    agent = make_agent("linear_gaussian", seed=0, batch_size=100, n_standardize=50).learn(env, 3000)
    for feature in (-2.0, 0.0, 2.0):
        obs = np.zeros(N_CONTEXT)
        obs[0], obs[9] = feature, 1.0
        assert float(agent.predict(obs)[0][0]) == pytest.approx(2.0 + 0.5 * feature, abs=0.2)


GP_PULLS = 150
"""Pulls after which the contextual GP's greedy t_o must be within :data:`GP_TOLERANCE` of the optimum."""
GP_TOLERANCE = 0.3


def feature_dependent_bandit(noise_seed: int = 7) -> FakeFlightEnv:
    """A contextual bandit known in closed form: ``r = -(t_o - (2 + 3 x))^2 + N(0, 0.1^2)`` with
    ``x = sigmoid(obs[0])`` in (0, 1), so the best t_o runs from 2 to 5 s with the first feature."""
    noise = np.random.default_rng(noise_seed)
    return FakeFlightEnv(reward_fn=lambda t_o, obs: -(t_o - best_t_o(obs)) ** 2 + 0.1 * noise.normal())


def best_t_o(obs) -> np.ndarray:
    return 2.0 + 3.0 / (1.0 + np.exp(-np.asarray(obs)[..., 0]))


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_contextual_gp_finds_the_best_t_o_of_a_feature_dependent_bandit(seed):
    """After GP_PULLS pulls the greedy t_o is within GP_TOLERANCE s of the optimum on every one of 50
    held-out contexts whose feature lies within 2 sd of the training draws' (the t_o grid's step is
    0.1 s; beyond, a GP of 150 pulls extrapolates); a context-blind choice misses most of them by far more."""
    env = feature_dependent_bandit()
    env.reset(seed=seed)
    agent = make_agent("contextual_gp", n_standardize=50, seed=seed).learn(env, GP_PULLS)
    rng = np.random.default_rng(100 + seed)
    held_out = rng.normal(size=(50, N_CONTEXT))
    held_out[:, 0], held_out[:, 9] = rng.uniform(-2.0, 2.0, 50), 1.0
    chosen = agent.action_map.to_seconds(agent.predict(held_out)[0]).reshape(-1)
    error = np.abs(chosen - best_t_o(held_out))
    assert error.max() < GP_TOLERANCE, (error.max(), error.mean())
    blind = np.abs(np.median(best_t_o(held_out)) - best_t_o(held_out))
    assert (blind > GP_TOLERANCE).mean() > 0.5  # the context matters in this bandit


def test_contextual_gp_is_reproducible_and_a_malformed_file_is_refused_naming_file_and_field(tmp_path):
    runs = []
    for _ in range(2):
        env = feature_dependent_bandit()
        env.reset(seed=3)
        rows = []
        agent = make_agent("contextual_gp", **small_hp("contextual_gp")).learn(env, 12, callback=rows.append)
        runs.append((rows, agent))
    assert runs[0][0] == runs[1][0] and runs[0][1].kernel_params == runs[1][1].kernel_params  # same seed, same result
    path = tmp_path / "gp.json"
    runs[0][1].save(path)
    data = json.loads(path.read_text())
    assert len(data["state"]["t_os"]) == 12 and data["state"]["kernel_params"]["noise"] > 0  # data, not a pickle
    for field, value in (("returns", [1.0, 2.0]), ("kernel_params", {"amplitude": 1.0}), ("t_os", "x")):
        broken = json.loads(path.read_text())
        broken["state"][field] = value
        bad = tmp_path / f"bad-{field}.json"
        bad.write_text(json.dumps(broken))
        with pytest.raises(ValueError) as info:
            load_agent(bad)
        message = str(info.value)
        assert str(bad) in message and field in message and "\n" not in message, message
    broken = json.loads(path.read_text())
    broken["state"]["kernel_params"]["length_scales"][0] = -1.0
    bad = tmp_path / "bad-length.json"
    bad.write_text(json.dumps(broken))
    with pytest.raises(ValueError, match=r"bad-length\.json.*kernel_params\.length_scales must be > 0"):
        load_agent(bad)


# ---------------------------------------------------------------------------------------- save/load
@pytest.mark.parametrize("name", AGENT_NAMES)
def test_save_load_round_trip(name, tmp_path):
    sb3 = name in ("ppo", "sac")
    env = FakeFlightEnv(normalize_action=sb3)
    env.reset(seed=2)
    agent = make_agent(name, **small_hp(name)).learn(env, 16 if sb3 else 12)
    path = tmp_path / ("m.zip" if sb3 else "m.json")
    agent.save(path)
    again = load_agent(path)
    assert type(again) is type(agent)
    assert again.num_steps == agent.num_steps
    obs = np.random.default_rng(1).normal(size=(6, N_CONTEXT)).astype(np.float32)
    np.testing.assert_array_equal(agent.predict(obs)[0], again.predict(obs)[0])
    assert type(agent).load(path).action_map == agent.action_map
    if not sb3:  # learning goes on identically after a reload (RNG state saved too)
        e1, e2 = FakeFlightEnv(), FakeFlightEnv()
        e1.reset(seed=5), e2.reset(seed=5)
        r1, r2 = [], []
        agent.learn(e1, 5, callback=r1.append), again.learn(e2, 5, callback=r2.append)
        assert r1 == r2


def test_load_wrong_kind_or_corrupted_is_value_error(tmp_path):
    from agents.bandits import UCB1, GaussianThompson
    from agents.sb3 import PPOAgent

    env = FakeFlightEnv()
    env.reset(seed=0)
    p = tmp_path / "ucb.json"
    make_agent("ucb", grid=SHORT_GRID).learn(env, 6).save(p)
    with pytest.raises(ValueError, match="holds a 'ucb' agent"):
        GaussianThompson.load(p)
    with pytest.raises(ValueError, match="not an SB3 agent file"):
        PPOAgent.load(p)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_agent(bad)
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"hello": 1}))
    with pytest.raises(ValueError, match="format"):
        UCB1.load(other)
    data = json.loads(p.read_text())
    data["state"]["counts"] = [1, 2]
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="corrupted"):
        UCB1.load(broken)
    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"PK\x03\x04 definitely not a zip")
    with pytest.raises(ValueError):
        PPOAgent.load(junk)


# ---------------------------------------------------------------------------------------- config
def test_unknown_hyperparameter_is_value_error_naming_it(tmp_path):
    from impc_gym.experiments.common import run_config

    with pytest.raises(ValueError, match=r"'bogus'.*allowed: \[.*'c'"):
        make_agent("ucb", bogus=1)
    with pytest.raises(ValueError, match="'n_stepz'"):
        make_agent("ppo", n_stepz=3)
    cfg = tmp_path / "ucb.yml"
    cfg.write_text("impc_gym/FlightTime-v0:\n  c: 0.5\n  epsilom: 0.1\n")
    with pytest.raises(ValueError, match="'epsilom'"):
        run_config.load_hyperparams(cfg, "ucb", "impc_gym/FlightTime-v0")
    assert run_config.load_hyperparams(cfg, "ucb", "impc_gym/FlightTimeAdaptive-v0") == {}


@pytest.mark.parametrize("name", AGENT_NAMES)
def test_shipped_hyperparams_files_are_valid(name):
    from impc_gym.experiments.common import run_config

    for env_id in ("impc_gym/FlightTime-v0", "impc_gym/FlightTimeAdaptive-v0"):
        run_config.load_hyperparams(None, name, env_id)


# ---------------------------------------------------------------------------------------- train.py
def read_steps(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["step", "reward", "flight_time", "t_o"]
    return rows


def test_train_resume_continues_from_checkpoint(tmp_path, monkeypatch):
    from impc_gym.cli import train
    from impc_gym.experiments.common.run_dir import ProgressWriter

    cfg = tmp_path / "ucb.yml"
    cfg.write_text(f"impc_gym/FlightTime-v0:\n  grid: {SHORT_GRID}\n")
    out = tmp_path / "run"
    argv = ["--agent", "ucb", "--steps", "6", "--checkpoint-every", "3", "--out", str(out), "--config", str(cfg),
            "--no-progress-bar"]
    original = ProgressWriter.__call__

    def crash_at_5(self, rec):
        if rec["step"] == 5:
            raise KeyboardInterrupt("stopped")
        original(self, rec)

    monkeypatch.setattr(ProgressWriter, "__call__", crash_at_5)
    with pytest.raises(KeyboardInterrupt):
        train.main(argv)
    before = read_steps(out / "progress.csv")
    assert [int(r["step"]) for r in before] == [1, 2, 3, 4]
    assert json.loads((out / "checkpoint" / "state.json").read_text())["step"] == 3
    monkeypatch.setattr(ProgressWriter, "__call__", original)

    summary = train.main(["--resume", "--out", str(out), "--no-progress-bar"])
    rows = read_steps(out / "progress.csv")
    assert [int(r["step"]) for r in rows] == [1, 2, 3, 4, 5, 6]
    assert rows[:3] == before[:3]
    assert summary["steps"] == 6
    assert load_agent(out / "model.json").num_steps == 6
    # raise the total on resume: continues from 6 and keeps all rows
    train.main(["--resume", "--out", str(out), "--steps", "8", "--no-progress-bar"])
    assert [int(r["step"]) for r in read_steps(out / "progress.csv")] == list(range(1, 9))
    import yaml
    conf = yaml.safe_load((out / "config.yml").read_text())
    assert conf["steps"] == 8 and conf["hyperparams"]["grid"] == SHORT_GRID


def test_train_sb3_agent_writes_zip(tmp_path):
    from impc_gym.cli import train

    out = tmp_path / "ppo"
    cfg = tmp_path / "ppo.yml"
    cfg.write_text("impc_gym/FlightTime-v0:\n  n_steps: 4\n  batch_size: 4\n  n_epochs: 1\n")
    summary = train.main(["--agent", "ppo", "--steps", "8", "--checkpoint-every", "4", "--out", str(out),
                          "--config", str(cfg), "--no-progress-bar"])
    assert summary["steps"] == 8
    assert (out / "model.zip").exists() and len(read_steps(out / "progress.csv")) == 8
    agent = load_agent(out / "model.zip")
    assert agent.action_map.normalized
