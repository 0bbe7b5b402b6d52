"""Truth simulator: plant, tyres, powertrain, driver, manoeuvres, sensors, batch simulation.

This layer knows nothing of ``estimators`` or ``study``.
"""

__version__ = "0.1.0"
