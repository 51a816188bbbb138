"""The identified attitude response of an inner loop, cached on disk beside its compiled functions.

Identifying the response flies the attitude loop and fits it with SciPy (about a second with
SciPy's import); the result depends only on the plant, the settings' structure and the compiled
code, so :func:`attitude_response` keeps it under the same key as those functions and a controller
of a cached structure is built without flying or fitting anything.
"""

from __future__ import annotations

from impc_gym.codegen import cached_data, evaluation_mode
from impc_gym.controllers.cascade.settings import AttitudeResponse, MPCSettings
from impc_gym.plant import QuadrotorParams


def _identify(params: QuadrotorParams, settings: MPCSettings) -> dict:
    # SciPy's signal and optimize modules take about a second to import and only a cold cache needs
    # them, so the identification module loads here rather than with the controllers.
    from impc_gym.controllers.cascade.identification import identified_response

    response = identified_response(params, settings).response
    return {"gain": response.gain, "natural_frequency": response.natural_frequency, "damping": response.damping}


def attitude_response(params: QuadrotorParams, settings: MPCSettings) -> AttitudeResponse:
    """The second-order response the position MPC of ``settings`` plans with, identified from its own
    attitude loop (:func:`~impc_gym.controllers.cascade.identification.identified_response`) once
    per structure and machine.

    Args:
        params: the nominal quadrotor.
        settings: the cascade's settings (their structure is the key).
    """
    fields = cached_data("attitude_response", (params, settings.structure, evaluation_mode()),
                         lambda: _identify(params, settings))
    return AttitudeResponse(float(fields["gain"]), float(fields["natural_frequency"]), float(fields["damping"]))
