"""The Gymnasium environments FlightTime-v0 and FlightTimeAdaptive-v0."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import impc_gym  # noqa: F401  (registers the environments)
from impc_gym.controllers import make_controller
from impc_gym.core.scenarios import Scenario, ScenarioSampler, paper_scenario
from impc_gym.envs import FlightTimeAdaptiveEnv, FlightTimeEnv
from impc_gym.envs.flight_time import context_features
from impc_gym.envs.vector import TimeParameterVectorEnv
from impc_gym.simulation.flight import Flight, SimConfig, run_flight

BANDIT = "impc_gym/FlightTime-v0"
ADAPTIVE = "impc_gym/FlightTimeAdaptive-v0"
IDS = [BANDIT, ADAPTIVE]

# A scenario that ends within a few control steps: 49.9 m from a target that flies away at 5 m/s.
CRASH = {"target": {"kind": "line", "start": [49.9, 0.0, 0.0], "velocity": [5.0, 0.0, 0.0]}, "duration": 2.0}
# A short flight toward a far fixed point: never reached within 0.6 s.
UNREACHABLE = {"target": {"kind": "point", "position": [6.0, 0.0, 1.0]}, "duration": 0.6}


@pytest.fixture(scope="module")
def paper_reference():
    """The paper's flight with t_o = 2.4 through the runner (the reference for both envs)."""
    return run_flight(paper_scenario(), make_controller("impc", t_o=2.4))


def assert_same(a, b, where="data"):
    """Exact equality of nested dicts / lists / arrays / scalars (NaN equals NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{where}: keys {a.keys()} != {b.keys()}"
        for k in a:
            assert_same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b), f"{where}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, f"{where}: {a!r} != {b!r}"
        if a.dtype == object:
            for i, (x, y) in enumerate(zip(a.ravel(), b.ravel())):
                assert_same(x, y, f"{where}[{i}]")
        else:
            np.testing.assert_array_equal(a, b, err_msg=where)
    else:
        assert type(a) is type(b), f"{where}: {type(a)} != {type(b)}"
        assert a == b or (a != a and b != b), f"{where}: {a!r} != {b!r}"


# ---------------------------------------------------------------- registration and the API checkers

@pytest.mark.parametrize("env_id", IDS)
def test_registered_and_made(env_id):
    env = gym.make(env_id)
    assert isinstance(env.unwrapped, (FlightTimeEnv, FlightTimeAdaptiveEnv))
    assert env.action_space == gym.spaces.Box(0.5, 10.0, (1,), np.float32)
    assert env.observation_space.shape == (17,)
    assert np.all(np.isfinite(env.observation_space.low)) and np.all(np.isfinite(env.observation_space.high))
    env.close()
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_checkers_pass_without_warnings(env_id):
    """gymnasium's and SB3's checkers on the normalised action space (the one both recommend)."""
    env = gym.make(env_id, normalize_action=True, scenario_sampler=True)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)
    assert [str(w.message) for w in caught] == []


@pytest.mark.parametrize("env_id", IDS)
def test_checkers_on_seconds_action_warn_only_about_normalisation(env_id):
    """With t_o in seconds both checkers pass; their only remark is the [-1, 1] recommendation."""
    env = gym.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    assert messages and all("normalized" in m for m in messages), messages


# ---------------------------------------------------------------- the flight flown is the runner's

def test_bandit_paper_flight_matches_runner(paper_reference):
    env = gym.make(BANDIT)
    obs, info = env.reset(seed=0)
    assert info["scenario"] == paper_scenario().to_dict()
    np.testing.assert_allclose(obs[:9], [-5, 0, -0.5, 0, 2 * math.pi, 0, -(2 * math.pi / 5) ** 2 * 5, 0, 0], rtol=1e-6)
    for action in (np.array([2.4]), 2.4):
        env.reset()
        _, reward, terminated, truncated, info = env.step(action)
        assert info["t_o"] == 2.4 and not info["t_o_clipped"]
        assert info["flight_time"] == paper_reference.flight_time is not None
        assert reward == -paper_reference.flight_time
        assert (terminated, truncated) == (True, False)
        assert info["reached"] and not info["crashed"] and info["solver_failures"] == 0
    env.reset()
    # A float32 action carries float32 rounding into t_o; the flight time is the runner's for that t_o.
    _, reward32, _, _, info = env.step(np.array([2.4], np.float32))
    assert info["t_o"] == float(np.float32(2.4))
    assert info["flight_time"] == run_flight(paper_scenario(), make_controller("impc", t_o=info["t_o"])).flight_time


def test_adaptive_constant_t_o_returns_minus_flight_time(paper_reference):
    env = gym.make(ADAPTIVE)
    obs, info = env.reset(seed=0)
    assert obs[13] == np.float32(2.4) and obs[12] == 0.0
    rewards = []
    while True:
        obs, reward, terminated, truncated, info = env.step(np.array([2.4]))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and not truncated and info["reached"]
    assert info["flight_time"] == paper_reference.flight_time
    assert all(r == -0.25 for r in rewards[:-1])
    assert 0 < -rewards[-1] <= 0.25
    assert math.isclose(rewards[-1], -(paper_reference.flight_time - 0.25 * (len(rewards) - 1)), abs_tol=1e-12)
    assert math.isclose(sum(rewards), -paper_reference.flight_time, abs_tol=1e-9)
    assert obs in env.observation_space


def test_flight_class_reproduces_run_flight(paper_reference):
    controller = make_controller("impc", t_o=2.4)
    for config in (SimConfig(), SimConfig(stop_at_reach=True)):
        reference = run_flight(paper_scenario(), controller, config)
        flight = Flight(paper_scenario(), controller, config)
        while not flight.done:
            flight.advance_until(flight.t + 0.37)
        log = flight.log()
        assert log.metrics == reference.metrics
        np.testing.assert_array_equal(log.states, reference.states)
        np.testing.assert_array_equal(log.inputs, reference.inputs)
        assert flight.reach_time == reference.flight_time == paper_reference.flight_time


# ---------------------------------------------------------------- scenarios, seeding, rewards at the edges

@pytest.mark.parametrize("env_id", IDS)
def test_passed_scenario_is_flown(env_id):
    scenario = {"target": {"kind": "line", "start": [3, 1, 1], "velocity": [0, 1, 0]}, "mass_scale": 1.1,
                "wind": [0.2, -0.1, 0], "duration": 4}
    expected = Scenario.from_dict(scenario).to_dict()
    env = gym.make(env_id, scenario_sampler=True)
    _, info = env.reset(seed=1, options={"scenario": scenario})
    assert info["scenario"] == expected
    assert env.unwrapped.scenario == Scenario.from_dict(scenario)
    info = {}
    terminated = truncated = False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(np.array([3.0]))
    assert info["scenario"] == expected
    with pytest.raises(ValueError, match="scenario.mass_scale"):
        env.reset(options={"scenario": {"mass_scale": 7.0}})
    with pytest.raises(ValueError, match="unknown key"):
        env.reset(options={"scenaro": scenario})


@pytest.mark.parametrize("env_id", IDS)
def test_seeding_reproduces(env_id):
    env = gym.make(env_id, scenario_sampler=True)

    def episode(seed):
        obs, info = env.reset(seed=seed)
        out = [(obs, info)]
        for action in (4.0, 1.0, 7.0):
            obs, reward, terminated, truncated, info = env.step(np.array([action]))
            out.append((obs, reward, terminated, truncated, info))
            if terminated or truncated:
                break
        return out

    first, again, other = episode(5), episode(5), episode(6)
    for a, b in zip(first, again):
        for x, y in zip(a, b):
            assert_same(x, y)
    assert first[0][1]["scenario"] != other[0][1]["scenario"]
    # The sampler's draws come from np_random: the seed fixes the scenario.
    assert first[0][1]["scenario"] == ScenarioSampler().sample(np.random.default_rng(5)).to_dict()


@pytest.mark.parametrize("env_id", IDS)
def test_crash_penalty(env_id):
    env = gym.make(env_id)
    env.reset(options={"scenario": CRASH})
    total = 0.0
    terminated = truncated = False
    while not (terminated or truncated):
        obs, reward, terminated, truncated, info = env.step(np.array([2.0]))
        total += reward
    assert terminated and not truncated and info["crashed"] and not info["reached"]
    assert total == -(CRASH["duration"] + 1 + 50.0)
    assert obs in env.observation_space


def test_unreached_rewards():
    env = gym.make(BANDIT)
    env.reset(options={"scenario": UNREACHABLE})
    _, reward, terminated, _, info = env.step(np.array([2.0]))
    assert terminated and not info["reached"] and not info["crashed"] and info["flight_time"] is None
    assert reward == -(0.6 + 1 + info["final_distance"]) and 0 < info["final_distance"] < 50
    env = gym.make(ADAPTIVE)
    env.reset(options={"scenario": UNREACHABLE})
    steps = [env.step(np.array([2.0])) for _ in range(3)]
    assert [s[1] for s in steps[:2]] == [-0.25, -0.25]
    assert math.isclose(steps[2][1], -0.1, abs_tol=1e-12)
    assert [(s[2], s[3]) for s in steps] == [(False, False), (False, False), (False, True)]
    assert steps[2][4]["t"] == pytest.approx(0.6)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([2.0]))


def test_adaptive_t_o_reaches_the_controller():
    env = gym.make(ADAPTIVE, normalize_action=True, decision_period=0.5)
    obs, _ = env.reset(seed=0)
    for a, t_o in ((-1.0, 0.5), (1.0, 10.0), (0.0, 5.25)):
        obs, _, _, _, info = env.step(np.array([a], np.float32))
        assert info["t_o"] == t_o and env.unwrapped.controller.t_o == t_o and obs[13] == np.float32(t_o)
    assert obs[12] == pytest.approx(1.5)
    with pytest.raises(ValueError, match="decision_period"):
        gym.make(ADAPTIVE, decision_period=0.015)


# ---------------------------------------------------------------- actions

def test_normalized_actions_map_linearly():
    env = gym.make(BANDIT, normalize_action=True)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    u = env.unwrapped
    assert u.t_o_from_action(np.array([-1.0])) == (0.5, False)
    assert u.t_o_from_action(np.array([1.0])) == (10.0, False)
    assert u.t_o_from_action(np.array([0.0])) == (5.25, False)
    assert u.t_o_from_action(np.array([-0.5])) == (0.5 + 0.25 * 9.5, False)
    assert u.t_o_from_action(np.array([3.0])) == (10.0, True)
    assert u.t_o_from_action(np.array([-1.5], np.float32)) == (0.5, True)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([0.0], np.float32))
    assert info["t_o"] == 5.25 and not info["t_o_clipped"]
    custom = gym.make(BANDIT, normalize_action=True, t_o_range=(1.0, 3.0)).unwrapped
    assert custom.t_o_from_action(np.array([0.5])) == (2.5, False)


def test_seconds_actions_clip_and_flag():
    env = gym.make(BANDIT)
    u = env.unwrapped
    assert u.t_o_from_action(np.array([0.1])) == (0.5, True)
    assert u.t_o_from_action(np.array([12.0])) == (10.0, True)
    assert u.t_o_from_action(np.array([10.0], np.float32)) == (10.0, False)
    assert u.t_o_from_action(np.float64(3.5)) == (3.5, False)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([25.0]))
    assert info["t_o"] == 10.0 and info["t_o_clipped"]


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("normalize", [False, True])
@pytest.mark.parametrize("action", [np.array([np.nan]), np.array([np.inf]), np.array([-np.inf]),
                                    np.array([1.0, 2.0]), np.array([[1.0]]), np.zeros(0), "fast", None])
def test_invalid_actions_raise(env_id, normalize, action):
    env = gym.make(env_id, normalize_action=normalize)
    env.reset(seed=0)
    expected = r"\[-1, 1\]" if normalize else r"\[0.5, 10\] s"
    with pytest.raises(ValueError, match=r"action .*" + expected):
        env.step(action)


# ---------------------------------------------------------------- vector environments

# The bandit's vector test passes a sampler instance (pickled to the async workers).
SAMPLERS = {BANDIT: ScenarioSampler(radius_range=(3.0, 5.0), wind_max=0.2), ADAPTIVE: True}


def run_vector(env_id, mode, steps=3):
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode=mode, scenario_sampler=SAMPLERS[env_id])
    try:
        out = [envs.reset(seed=11)]
        for k in range(steps):
            out.append(envs.step(np.array([[1.0 + 2 * k], [6.0 - k]])))
    finally:
        envs.close()
    return out


@pytest.mark.parametrize("env_id", IDS)
def test_sync_and_async_vector_envs_agree(env_id):
    sync = run_vector(env_id, "sync")
    async_ = run_vector(env_id, "async")
    for a, b in zip(sync, async_):
        for x, y in zip(a, b):
            assert_same(x, y)
    # Each sub-environment also equals a lone one seeded the same (flights interleaved in one process
    # share compiled code but neither plant mismatch nor controller state).
    for i in range(2):
        env = gym.make(env_id, scenario_sampler=SAMPLERS[env_id])
        obs, _ = env.reset(seed=11 + i)
        np.testing.assert_array_equal(obs, sync[0][0][i])
        obs, reward, *_ = env.step(np.array([(1.0, 6.0)[i]]))
        np.testing.assert_array_equal(obs, sync[1][0][i])
        assert reward == sync[1][1][i]


# ---------------------------------------------------------------- rendering

@pytest.mark.parametrize("env_id", IDS)
def test_rgb_array_render(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    env.reset(seed=0)
    for stepped in (False, True):  # before the flight, then after one step
        if stepped:
            env.step(np.array([2.4]))
        frame = env.render()
        assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
        assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 100 and frame.shape[1] > 100
        assert frame.std() > 0  # not a blank canvas
    plain = gym.make(env_id)
    plain.reset(seed=0)
    assert plain.render() is None
    with pytest.raises(ValueError, match="render_mode"):
        (FlightTimeEnv if env_id == BANDIT else FlightTimeAdaptiveEnv)(render_mode="ansi")


@pytest.mark.parametrize("env_id", IDS)
def test_human_render_draws_the_frames_in_a_pyplot_window(env_id, monkeypatch):
    """``render_mode="human"`` needs matplotlib only (no pygame): reset and step redraw one window
    holding the rgb_array frame."""
    import matplotlib
    import matplotlib.pyplot as plt

    matplotlib.use("Agg")
    monkeypatch.setattr(plt, "show", lambda **kwargs: None)  # Agg has no window to show
    env = gym.make(env_id, render_mode="human")
    env.reset(seed=0)
    window = env.unwrapped._window
    assert window._figure is not None and plt.fignum_exists(window._figure.number)
    env.step(np.array([2.4]))
    assert env.render() is None
    np.testing.assert_array_equal(window._image.get_array(), env.unwrapped.frame())
    env.close()
    assert window._figure is None


@settings(max_examples=40, deadline=None)
@given(start=st.tuples(*[st.floats(-8, 8)] * 2, st.floats(0.2, 2)), velocity=st.tuples(*[st.floats(-3, 3)] * 2),
       angle=st.floats(0, 2 * math.pi))
def test_the_invariant_features_do_not_change_when_the_scene_turns_about_the_vertical(start, velocity, angle):
    def obs(turn):
        c, s = math.cos(turn), math.sin(turn)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        target = {"kind": "line", "start": list(rot @ np.array(start)), "velocity": list(rot @ np.array([*velocity, 0.0]))}
        return context_features(Scenario.from_dict({"target": target})), rot

    (base, _), (turned, rot) = obs(0.0), obs(angle)
    np.testing.assert_allclose(turned[13:], base[13:], atol=1e-4)
    np.testing.assert_allclose(turned[:3], rot @ base[:3], atol=1e-4)
    offset, vel = -np.array(start, float), np.array([*velocity, 0.0])
    assert base[13] == pytest.approx(np.linalg.norm(offset), abs=1e-5)
    assert base[16] == pytest.approx(offset @ vel / np.linalg.norm(offset), abs=1e-5)  # > 0: target comes closer


# ---------------------------------------------------------------- the native vector envs

NORMALIZED = ["impc_gym/FlightTimeNormalized-v0", "impc_gym/FlightTimeAdaptiveNormalized-v0"]
# Short random chases (radius 3-5 m): a lane's flight takes a few tens of milliseconds.
SHORT = ScenarioSampler(radius_range=(3.0, 5.0), wind_max=0.2)


@pytest.mark.parametrize("env_id", IDS + NORMALIZED)
@pytest.mark.parametrize("mode", [None, "vector_entry_point"])
def test_make_vec_returns_the_native_same_step_vector_env(env_id, mode):
    envs = gym.make_vec(env_id, num_envs=3, vectorization_mode=mode)
    try:
        assert isinstance(envs, TimeParameterVectorEnv)
        assert envs.metadata["autoreset_mode"] is gym.vector.AutoresetMode.SAME_STEP
        single = gym.make(env_id)
        assert envs.single_observation_space == single.observation_space
        assert envs.single_action_space == single.action_space
        assert envs.action_space == gym.vector.utils.batch_space(single.action_space, 3)
        assert envs.observation_space.contains(envs.reset(seed=0)[0])
        assert "same-step autoreset" in TimeParameterVectorEnv.__doc__
    finally:
        envs.close()


def lane_steps(env_id, seed, actions, **kwargs):
    """What one plain env does under the vector env's seeding rule: reset with ``seed``, then a
    reset without a seed whenever an episode ends: ``[(obs, reward, terminated, truncated, info)]``."""
    env = gym.make(env_id, **kwargs)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        next_obs = env.reset()[0] if terminated or truncated else obs
        out.append((obs, reward, terminated, truncated, info, next_obs))
    env.close()
    return out


def lane_info(infos, i):
    """Lane ``i``'s entries of a vector info dict (the keys its mask marks), as plain Python values
    (the batched arrays hold a float as ``np.float64``, a list as an object)."""
    def plain(value):
        return value.item() if isinstance(value, np.generic) else value
    return {k: (lane_info(v, i) if isinstance(v, dict) else plain(v[i])) for k, v in infos.items()
            if not k.startswith("_") and infos[f"_{k}"][i]}


def test_bandit_lanes_fly_exactly_the_plain_envs_flights_and_never_a_reset_step():
    n = 3
    actions = np.array([[[1.0], [2.4], [6.0]], [[3.0], [0.5], [9.0]]], dtype=np.float32)
    envs = gym.make_vec(BANDIT, num_envs=n, scenario_sampler=SHORT)
    obs, _ = envs.reset(seed=40)
    results = [envs.step(a) for a in actions]
    envs.close()
    for i in range(n):
        plain = lane_steps(BANDIT, 40 + i, actions[:, i], scenario_sampler=SHORT)
        np.testing.assert_array_equal(obs[i], plain[0])
        for k, (next_obs, rewards, terminated, truncated, infos) in enumerate(results):
            p_obs, p_reward, p_terminated, p_truncated, p_info, p_next = plain[k + 1]
            assert rewards[i] == p_reward < 0  # a flight's reward, never a reset step's 0
            assert terminated[i] and p_terminated and not truncated[i]
            np.testing.assert_array_equal(next_obs[i], p_next)  # the next scenario's observation
            np.testing.assert_array_equal(infos["final_obs"][i], p_obs)
            assert_same(lane_info(infos["final_info"], i), p_info)


def test_adaptive_lanes_reset_where_their_episode_ends_and_match_the_plain_env():
    actions = np.array([[[1.0], [6.0]]] * 4, dtype=np.float32)  # the 0.6-s flights end at the third step
    envs = gym.make_vec(ADAPTIVE, num_envs=2)
    envs.reset(seed=3, options={"scenario": UNREACHABLE})
    results = [envs.step(a) for a in actions]
    envs.close()
    ended = [bool(r[2][0] or r[3][0]) for r in results]
    assert ended == [False, False, True, False]
    for i in range(2):
        plain = lane_steps(ADAPTIVE, 3 + i, actions[:3, i])
        env = gym.make(ADAPTIVE)
        env.reset(seed=3 + i, options={"scenario": UNREACHABLE})
        for k in range(3):
            p_obs, p_reward, p_terminated, p_truncated, p_info = env.step(actions[k, i])
            next_obs, rewards, terminated, truncated, infos = results[k]
            assert (rewards[i], terminated[i], truncated[i]) == (p_reward, p_terminated, p_truncated)
            if k < 2:
                np.testing.assert_array_equal(next_obs[i], p_obs)
                assert "final_info" not in infos
            else:
                np.testing.assert_array_equal(infos["final_obs"][i], p_obs)
                assert_same(lane_info(infos["final_info"], i), p_info)
                np.testing.assert_array_equal(next_obs[i], env.reset()[0])  # the sampler's next scenario
        assert len(plain) == 4


def test_vector_env_checks_as_gymnasiums_env_checker_does_for_one_env():
    """gymnasium has no checker for vector envs: the checks of ``check_env`` that apply to one,
    namely seeded determinism, observations inside the space, data not reused, and a bad call refused."""
    def run(seed):
        envs = gym.make_vec(BANDIT, num_envs=2, scenario_sampler=SHORT)
        obs, info = envs.reset(seed=seed)
        first = obs.copy()
        step = envs.step(np.array([[2.0], [4.0]], dtype=np.float32))
        assert np.array_equal(obs, first)  # the step did not write into the returned reset observation
        assert envs.observation_space.contains(step[0]) and step[1].dtype == np.float64
        assert step[2].dtype == np.bool_ and step[3].dtype == np.bool_
        with pytest.raises(ValueError, match="one row per lane"):
            envs.step(np.array([[2.0]], dtype=np.float32))
        envs.close()
        return obs, info, step

    assert gym.utils.env_checker.data_equivalence(run(5), run(5), exact=True)
    assert not np.array_equal(run(5)[0], run(6)[0])
    envs = gym.make_vec(BANDIT, num_envs=2)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.array([[2.0], [4.0]], dtype=np.float32))
    with pytest.raises(ValueError, match="num_envs"):
        gym.make_vec(BANDIT, num_envs=0)


def test_episode_statistics_count_one_episode_per_flight():
    """CleanRL's loop (gymnasium's vector RecordEpisodeStatistics) logs every flight as an episode."""
    envs = gym.wrappers.vector.RecordEpisodeStatistics(gym.make_vec(BANDIT, num_envs=2, scenario_sampler=SHORT))
    envs.reset(seed=1)
    returns = []
    for _ in range(2):
        _, rewards, _, _, infos = envs.step(np.array([[2.0], [4.0]], dtype=np.float32))
        assert infos["_episode"].all()
        np.testing.assert_array_equal(infos["episode"]["r"], rewards)
        np.testing.assert_array_equal(infos["episode"]["l"], [1, 1])
        returns += list(infos["episode"]["r"])
    envs.close()
    assert len(returns) == 4 and all(r < 0 for r in returns)


@pytest.mark.parametrize("env_id", NORMALIZED)
def test_normalized_ids_fix_the_action_map(env_id):
    plain_id = env_id.replace("Normalized", "")
    env = gym.make(env_id)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    assert env.unwrapped.t_o_from_action(np.array([-1.0]))[0] == 0.5
    assert env.unwrapped.t_o_from_action(np.array([1.0]))[0] == 10.0
    assert gym.make(env_id, normalize_action=True).action_space == env.action_space
    with pytest.raises(ValueError, match=f"for t_o in seconds make {plain_id}"):
        gym.make(env_id, normalize_action=False)
    with pytest.raises(ValueError, match=f"^{env_id}: unknown keyword argument"):
        gym.make(env_id, t_o_rnge=(1, 2))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gym_check_env(gym.make(env_id, scenario_sampler=True).unwrapped)
    assert [str(w.message) for w in caught] == []


def test_a_wrong_id_or_kwarg_says_which_to_use():
    with pytest.raises(ValueError, match=r"did you mean normalize_action\?"):
        gym.make(BANDIT, normalise_action=True)
    with pytest.raises(gym.error.NameNotFound, match="Did you mean: `FlightTimeNormalized`"):
        gym.make("impc_gym/FlightTimeNormalised-v0")
    with pytest.raises(ValueError, match="render_mode must be None or one of"):
        gym.make(BANDIT, render_mode="ansi")
