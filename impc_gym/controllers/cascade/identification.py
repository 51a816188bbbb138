"""Identification of the attitude loop's closed-loop response, the model the position MPC plans on.

The position MPC's tilt correction is a reference step for the attitude MPC and mixer below it.
This module flies that inner loop alone (the outer MPCs bypassed, the correction held), at hover,
for steps of the roll and of the pitch correction, and fits
``delta'' = omega^2 (gain * ref - delta) - 2 damping omega delta'`` to the angles by least squares
(SciPy), with a first-order fit (``delta' = (gain * ref - delta) / tau``) beside it for comparison.
Because it flies the controller's own inner loop, the model follows any change to the attitude
MPC's settings; :func:`identified_response` caches the fit per process and settings, and
:func:`attitude_response` keeps the fitted response on disk beside the compiled functions it was
flown with (:func:`~impc_gym.core.codegen.cached_data`), so a controller of a cached structure is built
without flying or fitting anything. SciPy's ``signal`` and ``optimize`` modules are imported by the
fit itself: they take about a second to import, and only a cold cache needs them.

Its command line is ``python -m impc_gym.cli.identify``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from impc_gym.controllers.base import cached
from impc_gym.controllers.cascade.attitude_loop import AttitudeLoop
from impc_gym.controllers.cascade.settings import AttitudeResponse, MPCSettings
from impc_gym.core.codegen import cached_data, evaluation_mode
from impc_gym.core.plant import Plant, QuadrotorParams
from impc_gym.core.scenarios import PointTarget

if TYPE_CHECKING:
    import scipy.signal

STEP_AMPLITUDES = (0.05, 0.2, 0.4, 0.6)
"""Correction steps, rad: from small corrections to the large ones of an aggressive start."""

STEP_DURATION = 0.6
"""Seconds recorded per step: several time constants of an attitude loop of about 0.1 s, so that each
response has settled before it ends."""


@dataclass(frozen=True)
class Identification:
    """A fitted attitude response and how well it and a first-order fit reproduce the steps.

    Attributes:
        response: the second-order fit the position MPC uses.
        first_order_gain, first_order_tau: the first-order fit (gain, time constant in s).
        rms, max_error: second-order fit error over all steps, rad.
        first_order_rms, first_order_max_error: the same for the first-order fit, rad.
        times: sample times of one step, s.
        amplitudes: the steps, rad (each flown on roll and on pitch).
        measured: ``(2 * len(amplitudes), len(times))`` angles, roll steps first.
    """

    response: AttitudeResponse
    first_order_gain: float
    first_order_tau: float
    rms: float
    max_error: float
    first_order_rms: float
    first_order_max_error: float
    times: np.ndarray
    amplitudes: tuple[float, ...]
    measured: np.ndarray

    def summary(self) -> dict:
        return {"second_order": dataclasses.asdict(self.response), "rms": self.rms, "max_error": self.max_error,
                "first_order": {"gain": self.first_order_gain, "tau": self.first_order_tau,
                                "rms": self.first_order_rms, "max_error": self.first_order_max_error},
                "amplitudes": list(self.amplitudes)}


def step_responses(params: QuadrotorParams, settings: MPCSettings,
                   amplitudes: tuple[float, ...] = STEP_AMPLITUDES) -> tuple[np.ndarray, np.ndarray]:
    """Fly the inner loop of ``settings`` at hover under held roll, then pitch, correction steps.

    Returns:
        times ``(n,)`` after the step (s) and angles ``(2 * len(amplitudes), n)`` (rad).
    """
    # The cascade's own inner loop, without the outer MPCs these steps bypass.
    controller = AttitudeLoop(params, settings)
    substeps = max(1, math.ceil(settings.control_dt / Plant.MAX_DT - 1e-9))
    plant = Plant(params, settings.control_dt / substeps, substeps)  # one call per control step
    count = int(round(STEP_DURATION / settings.control_dt))
    rows = []
    for axis in (0, 1):
        for amplitude in amplitudes:
            controller.reset(PointTarget(position_=(0.0, 0.0, 0.0)))
            held = np.zeros(3)
            held[axis] = amplitude
            state = np.zeros(12)
            angles = []
            for k in range(count):
                u = controller.compute_inner(k * settings.control_dt, state, held)
                state = plant.advance(state, u)[-1]
                angles.append(state[3 + axis])
            rows.append(angles)
    times = settings.control_dt * np.arange(1, count + 1)
    return times, np.asarray(rows)


def _second_order(gain: float, omega: float, damping: float) -> scipy.signal.lti:
    import scipy.signal  # heavy to import, needed only on a cold cache (module docstring)

    return scipy.signal.lti([gain * omega**2], [1.0, 2 * damping * omega, omega**2])


def _first_order(gain: float, tau: float) -> scipy.signal.lti:
    import scipy.signal

    return scipy.signal.lti([gain], [tau, 1.0])


def _model_steps(system, times: np.ndarray, amplitudes: tuple[float, ...]) -> np.ndarray:
    """``system``'s responses to the steps, roll steps then pitch steps, as :func:`step_responses` flies them."""
    import scipy.signal

    refs = np.concatenate([np.asarray(amplitudes)] * 2)
    _, unit = scipy.signal.step(system, T=np.concatenate([[0.0], times]))
    return refs[:, None] * unit[None, 1:]


def fit(times: np.ndarray, measured: np.ndarray, amplitudes: tuple[float, ...]) -> Identification:
    """Least-squares fits of the second- and first-order responses to the measured steps."""
    import scipy.optimize  # heavy to import, needed only on a cold cache (module docstring)

    res2 = scipy.optimize.least_squares(lambda th: (_model_steps(_second_order(*th), times, amplitudes) - measured).ravel(),
                                        x0=[1.0, 15.0, 0.9], bounds=([0.2, 0.5, 0.05], [5.0, 500.0, 20.0]))
    res1 = scipy.optimize.least_squares(lambda th: (_model_steps(_first_order(*th), times, amplitudes) - measured).ravel(),
                                        x0=[1.0, 0.1], bounds=([0.2, 1e-3], [5.0, 5.0]))
    err2, err1 = res2.fun, res1.fun
    gain, omega, damping = (float(v) for v in res2.x)
    return Identification(AttitudeResponse(gain, omega, damping), float(res1.x[0]), float(res1.x[1]),
                          float(np.sqrt(np.mean(err2**2))), float(np.abs(err2).max()),
                          float(np.sqrt(np.mean(err1**2))), float(np.abs(err1).max()),
                          times, tuple(amplitudes), measured)


_IDENTIFIED: dict = {}


def identified_response(params: QuadrotorParams | None = None, settings: MPCSettings | None = None) -> Identification:
    """The attitude response of the inner loop of ``settings`` (cached per process)."""
    params = params or QuadrotorParams()
    settings = settings or MPCSettings()
    return cached(_IDENTIFIED, (params, settings.without_impc),
                  lambda: fit(*step_responses(params, settings), STEP_AMPLITUDES))


def attitude_response(params: QuadrotorParams, settings: MPCSettings) -> AttitudeResponse:
    """The second-order response the position MPC of ``settings`` plans with, identified from its own
    attitude loop (:func:`identified_response`) once per structure and machine, and kept on disk.

    Args:
        params: the nominal quadrotor.
        settings: the cascade's settings (their structure is the key).
    """

    def identify() -> dict:
        return dataclasses.asdict(identified_response(params, settings).response)

    fields = cached_data("attitude_response", (params, settings.without_impc, evaluation_mode()), identify)
    return AttitudeResponse(float(fields["gain"]), float(fields["natural_frequency"]), float(fields["damping"]))


def plot(identification: Identification, path: str) -> None:
    """Measured steps against both fits, one panel per axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ident = identification
    r = ident.response
    second = _model_steps(_second_order(r.gain, r.natural_frequency, r.damping), ident.times, ident.amplitudes)
    first = _model_steps(_first_order(ident.first_order_gain, ident.first_order_tau), ident.times, ident.amplitudes)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    n = len(ident.amplitudes)
    for axis, name in enumerate(("roll", "pitch")):
        ax = axes[axis]
        for i in range(n):
            row = axis * n + i
            ax.plot(ident.times, ident.measured[row], "k", lw=1.5, label="inner loop" if i == 0 else None)
            ax.plot(ident.times, second[row], "C0--", label="second order" if i == 0 else None)
            ax.plot(ident.times, first[row], "C1:", label="first order" if i == 0 else None)
        ax.set_title(f"{name} correction steps")
        ax.set_xlabel("t after the step (s)")
    axes[0].set_ylabel("angle (rad)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
