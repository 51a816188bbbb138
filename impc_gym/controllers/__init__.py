"""Controllers: LQR, standard MPC and IMPC (the paper's three-MPC cascade, :mod:`.cascade`), the
full-state NMPC and its IMPC (one 12-state problem over the rotor inputs, :mod:`.nmpc`), and a factory
by name.

Beside the two families sit what they share: the controller interface (:mod:`.base`), the IMPC
term (:mod:`.impc`), the feed-forward tilt and tilt cone (:mod:`.tilt`), packed inputs
(:mod:`.layout`), the observer, the fast solver and its IPOPT yardstick (:mod:`.ipopt`), the tuned
presets' file, and the LQR baseline.

The classes are named for what they are: :class:`CascadeMPC` (the MPC and IMPC cascade),
:class:`CascadeLQR` (the same cascade with LQR laws), :class:`NMPC` (the full-state NMPC and its
IMPC); their IPOPT yardsticks add ``Reference`` in front (``ReferenceCascadeMPC``, ``ReferenceNMPC``)."""

from __future__ import annotations

import dataclasses

from impc_gym.controllers.base import Controller, SolverStats
from impc_gym.controllers.cascade.controller import CascadeMPC
from impc_gym.controllers.cascade.settings import PRESETS, AttitudeResponse, MPCSettings, settings_from
from impc_gym.controllers.lqr import CascadeLQR
from impc_gym.controllers.nmpc.controller import NMPC
from impc_gym.controllers.nmpc.settings import NMPC_PRESETS, NMPCSettings, nmpc_settings_from
from impc_gym.core.plant import QuadrotorParams

CONTROLLERS = ("lqr", "mpc", "impc", "nmpc", "nmpc-impc")


def flown_settings(name: str, settings: MPCSettings | NMPCSettings | None = None,
                   t_o: float | None = None) -> MPCSettings | NMPCSettings:
    """The settings the controller ``name`` flies when built from ``settings`` (see
    :func:`make_controller`): its family's defaults for ``None``; ``q_i = 0`` for ``"mpc"`` and
    ``"nmpc"``; for ``"impc"`` and ``"nmpc-impc"`` ``settings.q_i`` (1 when it is 0) and ``t_o`` when
    given; the LQR's unchanged.

    Raises:
        ValueError: an unknown name, or settings of the other family.
    """
    if name not in CONTROLLERS:
        raise ValueError(f"controller name must be one of {CONTROLLERS}, got {name!r}")
    family = NMPCSettings if name in ("nmpc", "nmpc-impc") else MPCSettings
    if settings is not None and not isinstance(settings, family):
        raise ValueError(f"controller {name!r} takes {family.__name__}, got {type(settings).__name__}")
    settings = settings or family()
    if name in ("mpc", "nmpc"):
        return dataclasses.replace(settings, q_i=0.0)
    if name in ("impc", "nmpc-impc"):
        changes = {"q_i": settings.q_i or 1.0}
        if t_o is not None:
            changes["t_o"] = float(t_o)
        return dataclasses.replace(settings, **changes)
    return settings


def make_controller(name: str, t_o: float | None = None, params: QuadrotorParams | None = None,
                    settings: MPCSettings | NMPCSettings | None = None) -> Controller:
    """A controller by name: ``"lqr"``, ``"mpc"``, ``"impc"`` (the cascade), ``"nmpc"`` or
    ``"nmpc-impc"`` (the full-state NMPC and its IMPC, :class:`NMPC`).

    All three share ``settings`` (weights, horizons, time steps; :class:`MPCSettings` defaults, the
    ``"damped"`` preset, when ``None``; ``settings_from("paper_literal")`` gives the paper's cascade
    read literally). ``"mpc"`` forces ``q_i = 0``; ``"impc"`` uses ``settings.q_i`` (1 when it is 0) and
    ``t_o`` when given. ``t_o`` can be changed later through ``controller.t_o`` without rebuilding.
    ``"nmpc"`` and ``"nmpc-impc"`` take :class:`NMPCSettings` (its defaults when ``None``) and read
    ``q_i`` and ``t_o`` the same way (:func:`flown_settings`).
    """
    settings = flown_settings(name, settings, t_o)
    if name in ("nmpc", "nmpc-impc"):
        return NMPC(params, settings)
    if name == "lqr":
        return CascadeLQR(params, settings)
    return CascadeMPC(params, settings)


__all__ = ["CONTROLLERS", "NMPC", "NMPC_PRESETS", "PRESETS", "AttitudeResponse", "CascadeLQR", "CascadeMPC", "Controller",
           "MPCSettings", "NMPCSettings", "SolverStats", "flown_settings", "make_controller", "nmpc_settings_from", "settings_from"]
