"""Controllers: LQR, standard MPC and IMPC (the paper's three-MPC cascade), the full-state NMPC and its
IMPC (one 12-state problem over the rotor inputs), and a factory by name."""

from __future__ import annotations

import dataclasses

from impc_gym.controllers.base import Controller, SolverStats
from impc_gym.controllers.cascade import CascadeMPC
from impc_gym.controllers.lqr import LQRController
from impc_gym.controllers.nmpc import NMPController
from impc_gym.controllers.nmpc_problem import NMPCSettings
from impc_gym.controllers.settings import PRESETS, AttitudeResponse, MPCSettings, settings_from
from impc_gym.plant import QuadrotorParams

CONTROLLERS = ("lqr", "mpc", "impc", "nmpc", "nmpc-impc")


def make_controller(name: str, t_o: float | None = None, params: QuadrotorParams | None = None,
                    settings: MPCSettings | NMPCSettings | None = None) -> Controller:
    """A controller by name: ``"lqr"``, ``"mpc"``, ``"impc"`` (the cascade), ``"nmpc"`` or
    ``"nmpc-impc"`` (the full-state NMPC and its IMPC, :class:`NMPController`).

    All three share ``settings`` (weights, horizons, time steps; :class:`MPCSettings` defaults, the
    ``"damped"`` preset, when ``None``; ``settings_from("paper_literal")`` gives the paper's cascade
    read literally). ``"mpc"`` forces ``q_i = 0``; ``"impc"`` uses ``settings.q_i`` (1 when it is 0) and
    ``t_o`` when given. ``t_o`` can be changed later through ``controller.t_o`` without rebuilding.
    ``"nmpc"`` and ``"nmpc-impc"`` take :class:`NMPCSettings` (its defaults when ``None``) and read
    ``q_i`` and ``t_o`` the same way.
    """
    if name in ("nmpc", "nmpc-impc"):
        if settings is not None and not isinstance(settings, NMPCSettings):
            raise ValueError(f"controller {name!r} takes NMPCSettings, got {type(settings).__name__}")
        settings = settings or NMPCSettings()
        changes = {"q_i": 0.0} if name == "nmpc" else {"q_i": settings.q_i or 1.0}
        if name == "nmpc-impc" and t_o is not None:
            changes["t_o"] = float(t_o)
        return NMPController(params, dataclasses.replace(settings, **changes))
    if settings is not None and not isinstance(settings, MPCSettings):
        raise ValueError(f"controller {name!r} takes MPCSettings, got {type(settings).__name__}")
    settings = settings or MPCSettings()
    if name == "lqr":
        return LQRController(params, settings)
    if name == "mpc":
        return CascadeMPC(params, dataclasses.replace(settings, q_i=0.0))
    if name == "impc":
        changes = {"q_i": settings.q_i or 1.0}
        if t_o is not None:
            changes["t_o"] = float(t_o)
        return CascadeMPC(params, dataclasses.replace(settings, **changes))
    raise ValueError(f"controller name must be one of {CONTROLLERS}, got {name!r}")


__all__ = ["CONTROLLERS", "PRESETS", "AttitudeResponse", "CascadeMPC", "Controller", "LQRController", "MPCSettings",
           "NMPCSettings", "NMPController", "SolverStats", "make_controller", "settings_from"]
