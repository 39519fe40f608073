"""The one table of controller defaults (spec §3.4 gains and the implementation settings).

Layer: core constants; imports nothing of the package. :class:`clustersync.gains.Gains`,
:class:`clustersync.controllers.ControllerConfig` and the scenario's ``[controller]``
section (:class:`clustersync.scenario.ControllerSpec`) read their field defaults from
:data:`DEFAULTS`; the shipped ``scenarios/paper.toml`` and
:func:`clustersync.scenario.default_scenario` are tested against it field by field.

=====================  ==============  ======  ==============================================
key                    default         unit    meaning
=====================  ==============  ======  ==============================================
mode                   "A"                     joining mode (cascade)
k                      1.0             1/s     inner-loop gain
mu, beta_g             1.0                     diagonal entries μ, β of S_G (32)
mu_bar, beta_bar       −0.3                    couplings μ̄, β̄ of S_G
k_q                    1.5             1/s     heading gain, every robot
K                      0.3             1/s     cluster gain, every position variable
rate_hz                50.0            Hz      control rate (ControllerConfig.dt = 1/rate_hz)
saturation             "curvature"             saturation mode
ref_speed_fraction     0.9                     reference clamp, fraction of v_max
omega_filter_tau       0.2             s       ω_id derivative filter time constant
v_min                  0.005           m/s     speed below which the heading is held
reference_leash        0.3             m       anti-windup radius of modes A and C
signed_beta            True                    signed shape angle
L                      2.0                     the paper's factor in ω̄ = Lkβ/(2n)
=====================  ==============  ======  ==============================================
"""

from __future__ import annotations

from types import MappingProxyType

#: Controller defaults by scenario ``[controller]`` key (read-only).
DEFAULTS = MappingProxyType({
    "mode": "A",
    "k": 1.0,
    "mu": 1.0,
    "mu_bar": -0.3,
    "beta_g": 1.0,
    "beta_bar": -0.3,
    "k_q": 1.5,
    "K": 0.3,
    "rate_hz": 50.0,
    "saturation": "curvature",
    "ref_speed_fraction": 0.9,
    "omega_filter_tau": 0.2,
    "v_min": 0.005,
    "reference_leash": 0.3,
    "signed_beta": True,
    "L": 2.0,
})

__all__ = ["DEFAULTS"]
