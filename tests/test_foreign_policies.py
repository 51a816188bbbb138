"""evaluate.py policies --policy with policies trained elsewhere: rl-zoo3 folders, SB3 zips, CleanRL and callables."""

from __future__ import annotations

import base64
import json
import pickle
import subprocess
import sys
import zipfile
from collections import OrderedDict
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

import impc_gym  # noqa: F401
from agents.foreign import foreign_config, foreign_model, load_policy
from agents.sb3_zip import read_sb3_zip
from agents.vecnormalize import read_vecnormalize
from impc_gym.cli import evaluate
from impc_gym.experiments.common.options import RunOptions
from impc_gym.experiments.evaluation import policies, policy_eval

ROOT = Path(__file__).resolve().parent.parent
FLIGHT, ADAPTIVE = "impc_gym/FlightTime-v0", "impc_gym/FlightTimeAdaptive-v0"
SCENARIOS = [
    {"target": {"kind": "point", "position": [1.0, 0.5, 0.5]}, "duration": 3.0},
    {"target": {"kind": "line", "start": [1.0, -0.5, 0.5], "velocity": [0.3, 0.0, 0.0]}, "duration": 3.0},
]


class _Marker:
    """Unpickling this creates the marker file: what a crafted file would do to whoever loads it."""

    def __init__(self, path: Path):
        self.path = str(path)

    def __reduce__(self):
        return open, (self.path, "w")


@pytest.fixture(scope="module")
def observations() -> np.ndarray:
    env = gym.make(FLIGHT, scenario_sampler=True)
    return np.array([env.reset(seed=i)[0] for i in range(100)])


def sb3_model(algo: str, env_id: str = FLIGHT, **kwargs):
    """An SB3 model on ``env_id`` with its weights drawn at random (so that the actions differ)."""
    import stable_baselines3

    env = gym.make(env_id, normalize_action=True) if env_id.startswith("impc_gym") else gym.make(env_id)
    model = getattr(stable_baselines3, algo)("MlpPolicy", env, seed=0, device="cpu", **kwargs)
    generator = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in model.policy.parameters():
            p.copy_(torch.randn(p.shape, generator=generator) * 0.1)
    return model


def zoo_folder(root: Path, model, env_id: str = FLIGHT, env_kwargs: dict | None = None, stats=None) -> Path:
    """rl-zoo3's log folder layout (``yaml.dump`` of OrderedDicts, as rl-zoo3 writes them)."""
    name = env_id.replace("/", "-")
    folder = root / "ppo" / f"{name}_1"
    (folder / name).mkdir(parents=True)
    model.save(folder / f"{name}.zip")
    args = OrderedDict([("algo", "ppo"), ("env", env_id), ("env_kwargs", None), ("seed", 1)])
    hyper = OrderedDict([("env_kwargs", env_kwargs if env_kwargs is not None else {"normalize_action": True}),
                         ("n_timesteps", 64), ("normalize", stats is not None), ("policy", "MlpPolicy")])
    (folder / name / "args.yml").write_text(yaml.dump(args))
    (folder / name / "config.yml").write_text(yaml.dump(hyper))
    if stats is not None:
        stats.save(folder / name / "vecnormalize.pkl")
    return folder


def vec_normalize(env_id: str = FLIGHT, steps: int = 20):
    """SB3's VecNormalize with statistics of a few random flights (its spaces seeded, as training does)."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = VecNormalize(DummyVecEnv([lambda: gym.make(env_id, normalize_action=True, scenario_sampler=True)]))
    venv.seed(0)
    venv.action_space.seed(0)
    venv.reset()
    for _ in range(steps):
        venv.step(np.array([venv.action_space.sample()]))
    return venv


# ---------------------------------------------------------------------------------------------- acting as SB3
@pytest.mark.parametrize("algo, kwargs", [("PPO", {}), ("PPO", {"use_sde": True}), ("A2C", {}), ("SAC", {}),
                                          ("TD3", {"policy_kwargs": {"net_arch": [32, 32]}})])
def test_an_sb3_zip_acts_exactly_as_sb3s_own_load(tmp_path, observations, algo, kwargs):
    import stable_baselines3

    sb3_model(algo, **kwargs).save(tmp_path / "model.zip")
    theirs = getattr(stable_baselines3, algo).load(tmp_path / "model.zip", device="cpu")
    ours = read_sb3_zip(tmp_path / "model.zip")
    actions = ours.predict(observations)[0]
    np.testing.assert_array_equal(actions, theirs.predict(observations, deterministic=True)[0])
    assert len(np.unique(actions)) > 50  # 100 observations, distinct actions: the comparison has teeth
    for obs in observations[:5]:  # one at a time, as evaluate.py asks
        np.testing.assert_array_equal(ours.predict(obs)[0], theirs.predict(obs, deterministic=True)[0])


def test_a_dqn_zip_with_pickled_policy_kwargs_acts_as_sb3s_own_load(tmp_path):
    from stable_baselines3 import DQN

    sb3_model("DQN", "CartPole-v1", policy_kwargs={"net_arch": [32], "activation_fn": torch.nn.ReLU}).save(
        tmp_path / "dqn.zip")
    obs = np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32)
    actions = read_sb3_zip(tmp_path / "dqn.zip").predict(obs)[0]
    np.testing.assert_array_equal(actions, DQN.load(tmp_path / "dqn.zip", device="cpu").predict(obs, deterministic=True)[0])
    assert set(actions) == {0, 1}
    with pytest.raises(ValueError, match=r"observation space Box.*\(4,\).*is that of neither env"):
        foreign_config(tmp_path / "dqn.zip")


def test_vecnormalize_statistics_normalize_as_sb3s(tmp_path, observations):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    vec_normalize().save(tmp_path / "vecnormalize.pkl")
    theirs = VecNormalize.load(tmp_path / "vecnormalize.pkl", DummyVecEnv([lambda: gym.make(FLIGHT)]))
    ours = read_vecnormalize(tmp_path / "vecnormalize.pkl", gym.make(FLIGHT).observation_space)
    np.testing.assert_array_equal(ours(observations), theirs.normalize_obs(observations))
    assert not np.array_equal(ours(observations), observations)


def test_a_zoo_folder_with_vecnormalize_acts_as_rl_zoo3_would(tmp_path, observations):
    from stable_baselines3 import PPO

    stats = vec_normalize()
    folder = zoo_folder(tmp_path, sb3_model("PPO"), stats=stats)
    model = foreign_model(folder)
    assert model == folder / "impc_gym-FlightTime-v0.zip"
    assert foreign_config(model) == {"env": FLIGHT, "env_kwargs": {},
                                     "action_map": {"low": 0.5, "high": 10.0, "normalized": True},
                                     "vecnormalize": str(model.parent / "impc_gym-FlightTime-v0" / "vecnormalize.pkl")}
    theirs = PPO.load(model, device="cpu").predict(stats.normalize_obs(observations), deterministic=True)[0]
    np.testing.assert_array_equal(load_policy(model).predict(observations)[0], theirs)


# ---------------------------------------------------------------------------------------------- the policies' env
def test_the_env_and_its_kwargs_come_from_the_policys_files(tmp_path):
    ppo = sb3_model("PPO")
    folder = zoo_folder(tmp_path / "a", ppo, env_kwargs={"normalize_action": True, "scenario_sampler": True,
                                                         "reward": "iae"})
    # scenario_sampler true or false is where training drew from (train.py's --random-scenarios), not
    # what the evaluation flies: a zoo run of the shipped hyperparameters is evaluated beside train.py's
    assert policies.run_config(folder)["env_kwargs"] == {"reward": "iae"}
    assert policies.run_env_id(folder) == FLIGHT
    # a plain zip says no env: the env is the one whose observation space is the zip's
    sb3_model("PPO", ADAPTIVE).save(tmp_path / "adaptive.zip")
    assert policies.run_config(tmp_path / "adaptive.zip") == {
        "env": ADAPTIVE, "action_map": {"low": 0.5, "high": 10.0, "normalized": True}}
    assert policies.resolve_env_config([str(tmp_path / "adaptive.zip")], {"reward": "itae"}) == {"reward": "itae"}
    with pytest.raises(ValueError, match="trained with env kwargs"):
        policies.resolve_env_config([str(folder)], {"reward": "itae"})
    assert policies.policy_names([str(folder), str(tmp_path / "adaptive.zip"), "pkg.mod:Policy"]) == [
        "impc_gym-FlightTime-v0_1", "adaptive", "Policy"]


def test_a_spaces_mismatch_names_both(tmp_path):
    wrong = zoo_folder(tmp_path / "a", sb3_model("PPO"), env_id=ADAPTIVE)  # a FlightTime-v0 model said adaptive
    with pytest.raises(ValueError, match=r"(?s)observation space Box\(.*is not that of impc_gym/FlightTimeAdaptive-v0"):
        policies.run_config(wrong)
    seconds = zoo_folder(tmp_path / "b", sb3_model("PPO"), env_kwargs={})  # trained on [-1, 1], said seconds
    with pytest.raises(ValueError, match=r"(?s)action space Box\(-1.0, 1.0.*normalize_action': False.*Box\(0.5, 10.0"):
        policies.run_config(seconds)
    sb3_model("PPO", "Pendulum-v1").save(tmp_path / "pendulum.zip")
    with pytest.raises(ValueError, match=r"(?s)observation space Box\(.*\(3,\).*is that of neither env"):
        policies.run_config(tmp_path / "pendulum.zip")


def test_a_callable_policy_states_its_env_and_is_checked(tmp_path, monkeypatch):
    (tmp_path / "mine.py").write_text(
        "import gymnasium as gym\nimport numpy as np\n"
        "def fixed(obs):\n    return np.array([0.0])\n"
        "fixed.env_id = 'impc_gym/FlightTimeAdaptive-v0'\nfixed.env_kwargs = {'normalize_action': True}\n"
        "class Wide:\n    observation_space = gym.spaces.Box(-1, 1, (3,))\n    def __call__(self, obs):\n"
        "        return np.array([1.0])\n"
        "class Configured:\n    env_kwargs = {'reward': 'iae'}\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    policy = load_policy("mine:fixed")
    assert policies.run_env_id("mine:fixed") == ADAPTIVE and policy.action_map.normalized
    np.testing.assert_array_equal(policy.predict(np.zeros(17, np.float32))[0], [0.0])
    with pytest.raises(ValueError, match=r"its observation space Box\(-1.0, 1.0, \(3,\).*not that of impc_gym/Fli"):
        policies.run_config(f"{tmp_path}/mine.py:Wide")
    with pytest.raises(ValueError, match="reward.*--env-config"):
        policies.run_config("mine:Configured")
    with pytest.raises(ValueError, match="mine has no absent"):
        policies.run_config("mine:absent")


# ---------------------------------------------------------------------------------------------- nothing runs
def pickled_data_zip(clean: Path, crafted: Path, marker: Path) -> None:
    """``clean`` with every pickled entry of its ``data`` replaced by a payload that creates ``marker``."""
    payload = base64.b64encode(pickle.dumps(_Marker(marker))).decode()
    with zipfile.ZipFile(clean) as src, zipfile.ZipFile(crafted, "w") as dst:
        for name in src.namelist():
            content = src.read(name)
            if name == "data":
                data = json.loads(content)
                for value in data.values():
                    if isinstance(value, dict) and ":serialized:" in value:
                        value[":serialized:"] = payload
                content = json.dumps(data).encode()
            dst.writestr(name, content)


def test_crafted_zips_and_vecnormalize_never_run_code(tmp_path, observations):
    from stable_baselines3 import PPO

    marker = tmp_path / "marker"
    folder = zoo_folder(tmp_path / "logs", sb3_model("PPO"))
    clean = folder / "impc_gym-FlightTime-v0.zip"
    crafted = tmp_path / "crafted.zip"
    pickled_data_zip(clean, crafted, marker)
    with pytest.raises(Exception):  # noqa: B017, PT011 (the payload breaks SB3's load after it ran)
        PPO.load(crafted)
    assert marker.exists(), "the payload is real: SB3's own load runs it"
    marker.unlink()
    # read safely, the crafted zip acts as the clean one and nothing runs
    np.testing.assert_array_equal(read_sb3_zip(crafted).predict(observations)[0],
                                  read_sb3_zip(clean).predict(observations)[0])
    weights = tmp_path / "weights.zip"
    with zipfile.ZipFile(clean) as src, zipfile.ZipFile(weights, "w") as dst:
        for name in src.namelist():
            if name == "policy.pth":
                torch.save({"weight": _Marker(marker)}, tmp_path / "payload.pt")
                dst.writestr(name, (tmp_path / "payload.pt").read_bytes())
            else:
                dst.writestr(name, src.read(name))
    with pytest.raises(ValueError, match=r"policy.pth: holds more than tensors"):
        read_sb3_zip(weights)
    (folder / "impc_gym-FlightTime-v0" / "vecnormalize.pkl").write_bytes(pickle.dumps(_Marker(marker)))
    with pytest.raises(ValueError, match=r"vecnormalize.pkl: refused by the restricted reader \(io.open is not admitted"):
        load_policy(clean)
    scen = tmp_path / "scenarios.json"
    scen.write_text(json.dumps(SCENARIOS[:1]))
    with pytest.raises(SystemExit) as info:
        evaluate.main(["policies", "--policy", str(folder), "--scenarios", str(scen), "--out", str(tmp_path / "ev"), "--no-bound",
                       "--no-plots", "--no-progress", "--tuning", "1", "--t-o-grid", "2.4"])
    assert info.value.code == 2
    assert not marker.exists()
    pickle.loads((folder / "impc_gym-FlightTime-v0" / "vecnormalize.pkl").read_bytes())
    assert marker.exists(), "the vecnormalize.pkl payload is real: pickle runs it"


def test_a_zip_bomb_member_is_refused(tmp_path):
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("data", b" " * (17 << 20))
        z.writestr("policy.pth", b"")
    assert bomb.stat().st_size < 100_000
    with pytest.raises(ValueError, match="'data' inflates to more than"):
        read_sb3_zip(bomb)


# ---------------------------------------------------------------------------------------------- the whole table
def test_zoo_sb3_and_cleanrl_policies_get_the_full_table(tmp_path, monkeypatch):
    """An rl-zoo3 folder, a plain SB3 zip of the re-choosing env and the CleanRL example, in one
    evaluation: each a row beside every baseline with its oracle gain, flown as the policy acts."""
    from stable_baselines3 import PPO

    monkeypatch.chdir(tmp_path)  # the example writes and reads runs/cleanrl/ here
    subprocess.run([sys.executable, str(ROOT / "examples" / "cleanrl_policy.py")], check=True, capture_output=True)
    folder = zoo_folder(tmp_path / "logs", sb3_model("PPO"), stats=vec_normalize())
    sb3_model("PPO", ADAPTIVE).save(tmp_path / "adaptive.zip")
    cleanrl = f"{ROOT / 'examples' / 'cleanrl_policy.py'}:CleanRLPolicy"
    spec = tmp_path / "scenarios.json"
    spec.write_text(json.dumps(SCENARIOS))
    res = policy_eval.evaluate_policies([str(folder), str(tmp_path / "adaptive.zip"), cleanrl], str(spec), 0, tmp_path / "ev",
                               policy_eval.EvaluationOptions(t_o_grid=[2.4], oracle_step=9.5, tuning=1, bound=False, echo=False,
                               make_plots=False), RunOptions(progress=False))
    policies = ["policy:impc_gym-FlightTime-v0_1", "policy:adaptive", "policy:CleanRLPolicy"]
    assert list(res["summary"])[:3] == policies and {"best_fixed", "oracle", "lqr", "mpc", "nmpc"} <= set(res["summary"])
    for p in policies:
        assert "oracle_gain_share" in res["summary"][p]
        assert all(r["error"] is None and r["reward"] is not None for r in res["rows"] if r["method"] == p)
    table = (tmp_path / "ev" / "results.md").read_text()
    assert all(f"| {p} |" in table for p in policies)
    # the zoo policy's t_o is SB3's action on rl-zoo3's normalized observation
    env = gym.make(FLIGHT, normalize_action=True).unwrapped
    model, stats = PPO.load(folder / "impc_gym-FlightTime-v0.zip", device="cpu"), read_vecnormalize(
        folder / "impc_gym-FlightTime-v0" / "vecnormalize.pkl", env.observation_space)
    for row, scenario in zip([r for r in res["rows"] if r["method"] == policies[0]], SCENARIOS):
        obs, _ = env.reset(options={"scenario": scenario})
        assert row["t_o"] == env.t_o_from_action(model.predict(stats(obs), deterministic=True)[0])[0]


# ---------------------------------------------------------------------------------------------- SB3 + VecNormalize
def sb3_trained_behind_vecnormalize(folder: Path):
    """PPO trained a few steps behind VecNormalize, saved as SB3's docs do: ``model.zip`` and
    ``vecnormalize.pkl`` side by side."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_vec_env("impc_gym/FlightTimeNormalized-v0", n_envs=2, seed=0,
                                     env_kwargs={"scenario_sampler": SHORT_SAMPLER}))
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu").learn(16)
    folder.mkdir(parents=True, exist_ok=True)
    model.save(folder / "model.zip")
    venv.save(folder / "vecnormalize.pkl")
    return folder / "model.zip"


SHORT_SAMPLER = {"radius_range": [3.0, 5.0], "duration": 3.0}


def test_an_sb3_zip_acts_on_the_vecnormalize_statistics_beside_it_as_sb3s_own_load(tmp_path, observations, caplog):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    zip_path = sb3_trained_behind_vecnormalize(tmp_path / "run")
    theirs_stats = VecNormalize.load(str(tmp_path / "run" / "vecnormalize.pkl"),
                                     make_vec_env("impc_gym/FlightTimeNormalized-v0", n_envs=1))
    theirs_stats.training = False
    theirs = PPO.load(zip_path, device="cpu").predict(theirs_stats.normalize_obs(observations), deterministic=True)[0]
    ours = load_policy(policies.find_model(str(zip_path)))
    actions = ours.predict(observations)[0]
    np.testing.assert_array_equal(actions, theirs)
    for obs in observations[:5]:  # one at a time, as evaluate.py asks
        np.testing.assert_array_equal(ours.predict(obs)[0],
                                      PPO.load(zip_path, device="cpu").predict(theirs_stats.normalize_obs(obs),
                                                                               deterministic=True)[0])
    assert len(np.unique(actions)) > 50  # 100 observations, distinct actions: the comparison has teeth
    raw = PPO.load(zip_path, device="cpu").predict(observations, deterministic=True)[0]
    assert not np.array_equal(raw, theirs)  # the statistics matter
    # the same statistics named by the query, from anywhere
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (tmp_path / "run" / "vecnormalize.pkl").rename(elsewhere / "stats.pkl")
    spec = f"{zip_path}?vecnormalize={elsewhere / 'stats.pkl'}"
    assert policies.policy_names([spec]) == ["model"]
    named = load_policy(policies.find_model(spec))
    np.testing.assert_array_equal(named.predict(observations)[0], actions)
    # without them: acts on raw observations, and says so in one line
    with caplog.at_level("WARNING", logger="impc_gym.policies"):
        alone = load_policy(policies.find_model(str(zip_path)))
    warned = [r.getMessage() for r in caplog.records]
    assert len(warned) == 1 and "\n" not in warned[0] and "trained behind VecNormalize" in warned[0], warned
    np.testing.assert_array_equal(alone.predict(observations)[0], raw)


def test_statistics_beside_a_zip_trained_without_normalisation_are_not_used(tmp_path, observations, caplog):
    from stable_baselines3 import PPO

    folder = tmp_path / "plain"
    folder.mkdir()
    model = PPO("MlpPolicy", gym.make("impc_gym/FlightTimeNormalized-v0", scenario_sampler=SHORT_SAMPLER),
                n_steps=8, batch_size=8, n_epochs=1, seed=0, device="cpu").learn(8)
    model.save(folder / "model.zip")
    vec_normalize().save(folder / "vecnormalize.pkl")
    with caplog.at_level("WARNING", logger="impc_gym.policies"):
        ours = load_policy(policies.find_model(str(folder / "model.zip")))
    assert any("is not used" in r.getMessage() for r in caplog.records)
    np.testing.assert_array_equal(ours.predict(observations)[0],
                                  PPO.load(folder / "model.zip", device="cpu").predict(observations, deterministic=True)[0])
    with pytest.raises(ValueError, match="unknown query key"):
        policies.find_model(f"{folder / 'model.zip'}?stats=x")
    with pytest.raises(ValueError, match="no file"):
        load_policy(policies.find_model(f"{folder / 'model.zip'}?vecnormalize={tmp_path / 'none.pkl'}"))


def test_a_retrained_checkpoint_or_new_statistics_change_the_policys_hash(tmp_path):
    checkpoint = tmp_path / "actor.pt"
    checkpoint.write_bytes(b"one")
    spec = f"{ROOT / 'examples' / 'cleanrl_ppo.py'}:CleanRLActor?path={checkpoint}"
    first = policies.policy_content_hash(policies.find_model(spec))
    checkpoint.write_bytes(b"two")
    assert policies.policy_content_hash(policies.find_model(spec)) != first


def test_a_normalised_id_names_the_action_map(tmp_path, monkeypatch):
    module = tmp_path / "normalised_policy.py"
    module.write_text("import numpy as np\nclass Half:\n    env_id = 'impc_gym/FlightTimeNormalized-v0'\n"
                      "    def __init__(self, scale='0.5'):\n        self.scale = float(scale)\n"
                      "    def __call__(self, obs):\n        return np.array([self.scale])\n")
    spec = f"{module}:Half?scale=-1"
    assert foreign_config(spec)["action_map"] == {"low": 0.5, "high": 10.0, "normalized": True}
    assert policies.policy_t_os({"half": spec}, SCENARIOS[:1]) == {"half": [0.5]}  # -1 -> the range's low end
    with pytest.raises(ValueError, match="unexpected keyword argument 'size'"):
        load_policy(f"{module}:Half?size=2")
    with pytest.raises(ValueError, match="key=value"):
        foreign_model(f"{module}:Half?scale")


# ---------------------------------------------------------------------------------------------- CleanRL, end to end
@pytest.mark.slow
def test_the_cleanrl_layout_ppo_trains_on_the_vector_env_and_its_actor_gets_the_full_table(tmp_path):
    """examples/cleanrl_ppo.py as shipped: one iteration (128 steps and its update) on the native vector
    env, one logged episode per flight, then ``evaluate.py policies --policy FILE.py:CleanRLActor?path=...`` into the table."""
    checkpoint = tmp_path / "actor.pt"
    done = subprocess.run([sys.executable, str(ROOT / "examples" / "cleanrl_ppo.py"), "--total-timesteps", "128",
                           "--num-envs", "8", "--num-steps", "16", "--update-epochs", "2", "--save-path",
                           str(checkpoint)], cwd=tmp_path, check=True, capture_output=True, text=True)
    episodes = [line for line in done.stdout.splitlines() if line.startswith("global_step=")]
    assert len(episodes) == 128  # every flight one episode, none a reset step
    assert all(float(line.split("episodic_return=")[1]) < 0 for line in episodes)
    state = torch.load(checkpoint, weights_only=True)
    assert state["normalize_observation"] and state["obs_var"].shape == (17,)
    spec = tmp_path / "scenarios.json"
    spec.write_text(json.dumps(SCENARIOS))
    policy = f"{ROOT / 'examples' / 'cleanrl_ppo.py'}:CleanRLActor?path={checkpoint}"
    assert evaluate.main(["policies", "--policy", policy, "--scenarios", str(spec), "--tuning", "1", "--no-bound", "--t-o-grid",
                          "2.4", "--oracle-step", "9.5", "--no-plots", "--no-progress", "--out",
                          str(tmp_path / "ev")]) == 0
    res = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert "| policy:CleanRLActor |" in (tmp_path / "ev" / "results.md").read_text()
    assert {"policy:CleanRLActor", "best_fixed", "oracle", "lqr", "mpc", "nmpc"} <= set(res["summary"])
    # its t_o is the actor's action on the observation normalised with the checkpoint's statistics
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        from cleanrl_ppo import Agent
    finally:
        sys.path.remove(str(ROOT / "examples"))
    actor = Agent(17, 1).actor_mean
    actor.load_state_dict(state["actor_mean"])
    env = gym.make("impc_gym/FlightTimeNormalized-v0").unwrapped
    for row, scenario in zip([r for r in res["rows"] if r["method"] == "policy:CleanRLActor"], SCENARIOS):
        obs, _ = env.reset(options={"scenario": scenario})
        norm = np.clip((obs - state["obs_mean"].numpy()) / np.sqrt(state["obs_var"].numpy() + state["obs_epsilon"]),
                       -10, 10).astype(np.float32)
        with torch.no_grad():
            action = actor(torch.as_tensor(norm)).numpy()
        assert row["t_o"] == env.t_o_from_action(action.astype(np.float64))[0]


def test_a_cleanrl_checkpoint_that_normalised_without_statistics_is_refused(tmp_path):
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        from cleanrl_ppo import Agent
    finally:
        sys.path.remove(str(ROOT / "examples"))
    checkpoint = tmp_path / "actor.pt"
    torch.save({"actor_mean": Agent(17, 1).actor_mean.state_dict(), "normalize_observation": True,
                "env_id": "impc_gym/FlightTimeNormalized-v0"}, checkpoint)
    policy = f"{ROOT / 'examples' / 'cleanrl_ppo.py'}:CleanRLActor?path={checkpoint}"
    with pytest.raises(ValueError, match="normalised observations, but it holds no observation statistics"):
        load_policy(policy)
    adaptive = f"{ROOT / 'examples' / 'cleanrl_ppo.py'}:CleanRLAdaptiveActor?path={checkpoint}"
    with pytest.raises(ValueError, match="use the actor class of that env"):
        load_policy(adaptive)
