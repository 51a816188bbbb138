"""Learning agents that choose the IMPC time parameter ``t_o``.

``make_agent(name, **hyperparams)`` builds one of :data:`AGENT_NAMES`; ``load_agent(path)`` reads any
saved agent (JSON for bandits / policy search; for ``ppo`` / ``sac`` a zip of JSON and tensors read with
``torch.load(weights_only=True)``: loading never unpickles code). Policies trained elsewhere (rl-zoo3,
stable-baselines3 zips, a user's callable) come in through :func:`agents.foreign.load_policy`.
Every agent has the interface of :class:`agents.base.Agent`.

======================  ==========================================================================
``epsilon_greedy``      :class:`agents.bandits.EpsilonGreedy`
``ucb``                 :class:`agents.bandits.UCB1`
``thompson``            :class:`agents.bandits.GaussianThompson`
``linucb``              :class:`agents.bandits.LinUCB` (contextual)
``cem``                 :class:`agents.policy_search.CrossEntropy`
``linear_gaussian``     :class:`agents.policy_search.LinearGaussian` (contextual)
``contextual_gp``       :class:`agents.contextual_gp.ContextualGP` (contextual; needs scikit-learn)
``ppo`` / ``sac``       :class:`agents.sb3.PPOAgent` / :class:`agents.sb3.SACAgent`
======================  ==========================================================================
"""

from __future__ import annotations

import inspect
import os
import zipfile

from agents.bandits import BANDITS
from agents.base import Agent, EpisodicAgent, read_agent_json
from agents.contextual_gp import GP_AGENTS
from agents.policy_search import POLICY_SEARCH
from agents.sb3 import SB3_AGENTS, SB3Agent

AGENTS: dict[str, type[EpisodicAgent]] = {**BANDITS, **POLICY_SEARCH, **GP_AGENTS}
SB3_NAMES = ("ppo", "sac")
AGENT_NAMES = (*AGENTS, *SB3_NAMES)


def agent_class(name: str) -> type[Agent]:
    """The class of the agent ``name``; ``ValueError`` naming the known ones."""
    if name in AGENTS:
        return AGENTS[name]
    if name in SB3_NAMES:
        return SB3_AGENTS[name]
    raise ValueError(f"unknown agent {name!r}; known: {list(AGENT_NAMES)}")


def allowed_hyperparams(name: str) -> list[str]:
    """The hyperparameters the agent ``name`` accepts."""
    cls = agent_class(name)
    if name in SB3_NAMES:
        own = [k for k in inspect.signature(cls.__init__).parameters if k not in ("self", "kwargs")]
        return sorted(set(own) | set(cls.allowed_keys()))
    return [k for k in inspect.signature(cls.__init__).parameters if k != "self"]


def validate_hyperparams(name: str, hyperparams: dict) -> None:
    """``ValueError`` naming the first unknown key and the allowed ones."""
    allowed = allowed_hyperparams(name)
    for key in hyperparams:
        if key not in allowed:
            raise ValueError(f"unknown hyperparameter {key!r} for agent {name!r}; allowed: {allowed}")


def make_agent(name: str, **hyperparams) -> Agent:
    """A new agent ``name`` of ``hyperparams`` (checked by :func:`validate_hyperparams`)."""
    validate_hyperparams(name, hyperparams)
    return agent_class(name)(**hyperparams)


def load_agent(path: str | os.PathLike) -> Agent:
    """Any saved agent: a PPO/SAC zip (:meth:`agents.sb3.SB3Agent.load`) or JSON; ``ValueError``
    naming the file when it is neither, or damaged."""
    if zipfile.is_zipfile(path):
        return SB3Agent.load(path)
    kind = read_agent_json(path)["kind"]
    if kind not in AGENTS:
        raise ValueError(f"{path}: unknown agent kind {kind!r}; known: {sorted(AGENTS)}")
    return AGENTS[kind].load(path)


__all__ = ["AGENTS", "AGENT_NAMES", "Agent", "agent_class", "allowed_hyperparams", "load_agent", "make_agent",
           "validate_hyperparams"]
