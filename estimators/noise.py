"""Noise model of the Gaussian filters: a prior shipped as data, adapted on the stream.

The prior (:class:`FilterNoise`, files in ``estimators/data/tuning/``) holds the measurement
standard deviations of ``yaw_rate``, ``ay`` and ``vx``, the process-noise spectral densities of
the five model states (:class:`estimators.model.State`), the bounds within which the filters may
adapt R, the adaptation time constant and the innovation gate. Nothing here reads the sensor
simulator: the noise of a real log is whatever that log's sensors have (an idle accelerometer
reads 4 m/s^2 where a spec sheet says 0.04), so the filters estimate R from their innovations
(covariance matching, see :mod:`estimators.gaussian`) and use the file as the starting point.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from estimators.validation import FileParameter
from vehicle.config import ConfigError, from_mapping, load_toml, param

_DATA_PACKAGE = "estimators.data.tuning"


@dataclass(frozen=True)
class FilterNoise:
    """Noise prior and adaptation settings of the Gaussian filters (SI units).

    Upper bounds are what a car's sensors and motion can have, generously: a measurement std
    of 1 rad/s (57 deg/s), 20 m/s^2 (2 g), 10 m/s; process densities far above the tuned ones
    (1e-4 to 1e-1); an adaptation memory of an hour; a gate of 100 sigma. Beyond, a value is
    a unit slip (deg for rad) or a digit too many, and the filter would run silently wrong.
    """

    yaw_rate_std_rad_s: float = param("rad/s", gt=0.0, le=1.0,
                                      doc="prior std of the yaw-rate channel")
    ay_std_m_s2: float = param("m/s^2", gt=0.0, le=20.0, doc="prior std of the ay channel")
    vx_std_m_s: float = param("m/s", gt=0.0, le=10.0, doc="prior std of the vx channel")
    process_vx_m2_s3: float = param("(m/s)^2/s", gt=0.0, le=100.0,
                                    doc="process noise density of vx")
    process_vy_m2_s3: float = param("(m/s)^2/s", gt=0.0, le=100.0,
                                    doc="process noise density of vy")
    process_yaw_rate_rad2_s3: float = param("(rad/s)^2/s", gt=0.0, le=10.0,
                                            doc="process noise density of the yaw rate")
    process_yaw_rate_bias_rad2_s3: float = param("(rad/s)^2/s", gt=0.0, le=1.0,
                                                 doc="random-walk density of the yaw-rate offset")
    process_ay_bias_m2_s5: float = param("(m/s^2)^2/s", gt=0.0, le=100.0,
                                         doc="random-walk density of the ay offset")
    initial_yaw_rate_bias_std_rad_s: float = param("rad/s", gt=0.0, le=0.5,
                                                   doc="initial std of the yaw-rate offset")
    initial_ay_bias_std_m_s2: float = param("m/s^2", gt=0.0, le=10.0,
                                            doc="initial std of the ay offset")
    yaw_rate_std_min_rad_s: float = param("rad/s", gt=0.0, le=1.0, doc="lower bound of adapted std")
    yaw_rate_std_max_rad_s: float = param("rad/s", gt=0.0, le=1.0, doc="upper bound of adapted std")
    ay_std_min_m_s2: float = param("m/s^2", gt=0.0, le=20.0, doc="lower bound of adapted std")
    ay_std_max_m_s2: float = param("m/s^2", gt=0.0, le=20.0, doc="upper bound of adapted std")
    vx_std_min_m_s: float = param("m/s", gt=0.0, le=10.0, doc="lower bound of adapted std")
    vx_std_max_m_s: float = param("m/s", gt=0.0, le=10.0, doc="upper bound of adapted std")
    adapt_time_constant_s: float = param("s", gt=0.0, le=3600.0, doc="memory of the R estimate")
    gate_sigma: float = param("1", gt=1.0, le=100.0,
                              doc="per-channel innovation gate in standard deviations")
    source: str = param("", default="", doc="where the numbers come from (provenance)")

    def validate(self, prefix: str = "") -> None:
        """Each prior lies within its adaptation bounds."""
        for name in ("yaw_rate_std_rad_s", "ay_std_m_s2", "vx_std_m_s"):
            stem, unit = name.split("_std_")
            lo = getattr(self, f"{stem}_std_min_{unit}")
            hi = getattr(self, f"{stem}_std_max_{unit}")
            value = getattr(self, name)
            if lo > hi:  # name the bounds themselves, not the prior they cannot hold
                raise ConfigError(f"{prefix}{stem}_std_min_{unit}: expected <= "
                                  f"{stem}_std_max_{unit} ({hi}), got {lo!r}")
            if not lo <= value <= hi:
                raise ConfigError(f"{prefix}{name}: expected within [{lo}, {hi}] (the "
                                  f"adaptation bounds {stem}_std_min_{unit} and "
                                  f"{stem}_std_max_{unit}), got {value!r}")

    @property
    def measurement_std(self) -> tuple[float, float, float]:
        """Prior std of (yaw_rate [rad/s], ay [m/s^2], vx [m/s]), Output order."""
        return (self.yaw_rate_std_rad_s, self.ay_std_m_s2, self.vx_std_m_s)

    @property
    def std_bounds(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(lower, upper) bounds of the adapted std, Output order."""
        return ((self.yaw_rate_std_min_rad_s, self.ay_std_min_m_s2, self.vx_std_min_m_s),
                (self.yaw_rate_std_max_rad_s, self.ay_std_max_m_s2, self.vx_std_max_m_s))

    @property
    def process_noise(self) -> tuple[float, float, float, float, float]:
        """Process-noise densities in :class:`estimators.model.State` order."""
        return (self.process_vx_m2_s3, self.process_vy_m2_s3, self.process_yaw_rate_rad2_s3,
                self.process_yaw_rate_bias_rad2_s3, self.process_ay_bias_m2_s5)


def available_noise() -> list[str]:
    """Names of the shipped noise/tuning files."""
    root = resources.files(_DATA_PACKAGE)
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def load_noise(noise: str | Path | FilterNoise = "default") -> FilterNoise:
    """A :class:`FilterNoise` from a shipped name, a TOML path or the object itself.

    Raises
    ------
    ConfigError
        Unknown name, or a field missing, unknown or out of range (the message names it).
    """
    if isinstance(noise, FilterNoise):
        return noise
    text = str(noise)
    path = Path(text)
    if not (text.endswith(".toml") or path.is_file()):
        if text not in available_noise():
            raise ConfigError(f"noise: unknown noise file {text!r}; shipped: "
                              f"{', '.join(available_noise())} (or give a TOML path)")
        path = Path(str(resources.files(_DATA_PACKAGE) / f"{text}.toml"))
    try:
        return from_mapping(FilterNoise, load_toml(path))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def noise_file() -> FileParameter:
    """The declaration of an estimator parameter that names a noise/tuning file.

    Accepts a shipped name, a TOML path or a :class:`FilterNoise`; the cache identity is the
    loaded file (:func:`load_noise`).
    """
    return FileParameter("noise", load=load_noise, loaded=FilterNoise)
