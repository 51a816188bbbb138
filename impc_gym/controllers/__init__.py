"""Controllers: LQR, standard MPC and IMPC (the paper's three-MPC cascade), and a factory by name."""

from __future__ import annotations

import dataclasses

from impc_gym.controllers.base import Controller, SolverStats
from impc_gym.controllers.cascade import CascadeMPC
from impc_gym.controllers.lqr import LQRController
from impc_gym.controllers.settings import PRESETS, AttitudeResponse, MPCSettings, settings_from
from impc_gym.plant import QuadrotorParams

CONTROLLERS = ("lqr", "mpc", "impc")


def make_controller(name: str, t_o: float | None = None, params: QuadrotorParams | None = None,
                    settings: MPCSettings | None = None) -> Controller:
    """A controller by name: ``"lqr"``, ``"mpc"`` or ``"impc"``.

    All three share ``settings`` (weights, horizons, time steps; :class:`MPCSettings` defaults, the
    ``"damped"`` preset, when ``None``; ``settings_from("paper_literal")`` gives the paper's cascade
    read literally). ``"mpc"`` forces ``q_i = 0``; ``"impc"`` uses ``settings.q_i`` (1 when it is 0) and
    ``t_o`` when given. ``t_o`` can be changed later through ``controller.t_o`` without rebuilding.
    """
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
           "SolverStats", "make_controller", "settings_from"]
