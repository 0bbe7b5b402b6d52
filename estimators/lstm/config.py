"""Channel sets and the training configuration of the LSTM estimators."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from vehicle.channels import BASIC_NAMES, SENSOR_NAMES

#: Named channel sets: the reference's 12 inputs (Table 1) and the 5 every vehicle log has.
CHANNEL_SETS: dict[str, tuple[str, ...]] = {
    "reference": SENSOR_NAMES,
    "basic": BASIC_NAMES,
}
#: The target the network learns: lateral velocity at the CoG [m/s] at the window's last sample.
TARGET = "true_vy"


def resolve_channels(channels: str | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Channel names from a set name (``reference``, ``basic``), a comma list or a sequence.

    Raises
    ------
    ValueError
        If a name is not a sensor channel of :data:`vehicle.channels.SENSOR_NAMES`, or repeats.
    """
    if isinstance(channels, str):
        names = CHANNEL_SETS.get(channels) or tuple(c.strip() for c in channels.split(","))
    else:
        names = tuple(channels)
    bad = [c for c in names if c not in SENSOR_NAMES]
    if bad or not names:
        raise ValueError(
            f"channels {bad or names!r} are not sensor channels; use a set name "
            f"({', '.join(CHANNEL_SETS)}) or names from {', '.join(SENSOR_NAMES)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"channels repeat: {names!r}")
    return names


@dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (reference Table 2 defaults).

    Parameters
    ----------
    channels : tuple of str
        Input sensor channels, in network input order.
    seq_len : int
        Window length [samples at 200 Hz]; 5 samples = 20 ms of history + the current one.
    hidden_size : int
        LSTM units.
    dense_size : int
        Units of the ReLU dense layer.
    lr : float
        Adam learning rate.
    betas : tuple of float
        Adam gradient and squared-gradient decay factors.
    eps : float
        Adam epsilon.
    batch_size : int
        Windows per gradient step.
    patience : int
        Early stopping: epochs without a new best validation loss before stopping.
    max_epochs : int
        Cap on the early-stopping phase [epochs]; also caps the retraining phase.
    split : {"random", "run"}
        ``random``: the reference split, windows drawn at random (nearly duplicate neighbours
        end up in train and test); ``run``: whole runs held out.
    test_fraction, val_fraction : float
        Test share of all windows (or runs); validation share of the rest.
    retrain : bool
        After early stopping, retrain from a fresh initialisation on training + validation for
        the best epoch count (the reference protocol). ``False`` keeps the early-stopped model.
    seed : int
        Seeds the initialisation, the split and every epoch's shuffle.
    stride : int
        Use every ``stride``-th training and validation window (neighbouring 200 Hz windows
        are near copies; a stride trades nothing but redundancy for epoch time). Test windows
        are all scored. 1 (every window) is the reference.
    """

    channels: tuple[str, ...] = SENSOR_NAMES
    seq_len: int = 5
    hidden_size: int = 128
    dense_size: int = 64
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.99)
    eps: float = 1e-8
    batch_size: int = 32
    patience: int = 5
    max_epochs: int = 100
    split: Literal["random", "run"] = "random"
    test_fraction: float = 0.1
    val_fraction: float = 0.1
    retrain: bool = True
    seed: int = 0
    stride: int = 1

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", resolve_channels(self.channels))
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        # Upper bounds: what the reference network's training can use (a 20 s window, 8x its
        # units); beyond, a slip of digits that would fill memory or never stop.
        for name, top in (("seq_len", 4000), ("hidden_size", 1024), ("dense_size", 4096),
                          ("batch_size", 65536), ("max_epochs", 10_000), ("stride", 10_000),
                          ("patience", 1000)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= top:
                raise ValueError(f"{name}: expected an integer in [1, {top}], got {value!r}")
        if not (isinstance(self.seed, int) and 0 <= self.seed <= 2**32 - 1):
            raise ValueError(f"seed: expected an integer in [0, 2^32 - 1], got {self.seed!r}")
        if not 0.0 < self.lr <= 1.0 or not 0.0 < self.eps <= 1e-2:
            raise ValueError(f"lr, eps: expected 0 < lr <= 1 and 0 < eps <= 0.01, got "
                             f"{self.lr!r}, {self.eps!r}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ValueError(f"betas: expected two values in [0, 1), got {self.betas!r}")
        if self.split not in ("random", "run"):
            raise ValueError(f"split must be 'random' or 'run', got {self.split!r}")
        for name in ("test_fraction", "val_fraction"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must lie in (0, 1), got {getattr(self, name)!r}")

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (tuples become lists)."""
        d = asdict(self)
        d["channels"] = list(self.channels)
        d["betas"] = list(self.betas)
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrainConfig:
        """Inverse of :meth:`to_json`; unknown keys are an error."""
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown training-configuration keys {unknown}")
        d = dict(d)
        if "channels" in d:
            d["channels"] = tuple(d["channels"])
        if "betas" in d:
            d["betas"] = tuple(d["betas"])
        return cls(**d)
