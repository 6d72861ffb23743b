"""Shared semantics of both backends (docs/semantics.md), in one place.

The lightweight engine and the libsumo backend import these definitions; neither keeps
a copy. Changing a number here changes it on both sides, which is what makes a
cross-check between them meaningful.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

#: A vehicle is *waiting* while its speed is below this (m/s) inside a control zone.
WAITING_SPEED_THRESHOLD = 0.1

#: Default length of the control zone before each controlled stop line (m): the paper's.
DEFAULT_CONTROL_ZONE_LENGTH = 30.0

#: RV commands.
STOP = 0
GO = 1

#: Junction modes, chosen per run for the controlled intersections.
JUNCTION_MODES = ("signal", "priority", "rv")


@dataclass(frozen=True)
class VehicleType:
    """IDM vehicle type; every field is written explicitly to SUMO's ``vType`` too."""

    id: str = "hv"
    length: float = 5.0  # m
    min_gap: float = 2.5  # m, standstill gap s0 to the leader's rear
    accel: float = 2.6  # m/s^2, IDM maximum acceleration a
    decel: float = 4.5  # m/s^2, IDM comfortable deceleration b
    emergency_decel: float = 9.0  # m/s^2, hardest physical braking
    tau: float = 1.0  # s, IDM desired time headway T
    delta: float = 4.0  # IDM acceleration exponent
    speed_factor: float = 1.0  # desired speed = lane speed limit * speed_factor
    color: str = "1,1,0"  # SUMO colour (r,g,b in 0..1)

    def validate(self) -> None:
        for name in ("length", "min_gap", "accel", "decel", "emergency_decel", "tau", "delta", "speed_factor"):
            value = getattr(self, name)
            if not (value == value) or value <= 0 or value == float("inf"):  # NaN, <= 0, inf
                raise ValueError(f"vehicle type {self.id!r}: {name} must be a finite positive number, got {value!r}")
        if self.emergency_decel < self.decel:
            raise ValueError(f"vehicle type {self.id!r}: emergency_decel ({self.emergency_decel}) < decel ({self.decel})")

    def sumo_attributes(self) -> dict[str, str]:
        """Attributes of the equivalent SUMO ``<vType>`` (IDM, no driver imperfection)."""
        return {
            "id": self.id,
            "carFollowModel": "IDM",
            "length": f"{self.length:g}",
            "minGap": f"{self.min_gap:g}",
            "accel": f"{self.accel:g}",
            "decel": f"{self.decel:g}",
            "emergencyDecel": f"{self.emergency_decel:g}",
            "apparentDecel": f"{self.decel:g}",
            "tau": f"{self.tau:g}",
            "delta": f"{self.delta:g}",
            "speedFactor": f"{self.speed_factor:g}",
            "speedDev": "0",
            "sigma": "0",
            "laneChangeModel": "LC2013",
            "color": self.color,
        }

    def as_dict(self) -> dict:
        return asdict(self)


HUMAN = VehicleType(id="hv", color="1,1,0")
ROBOT = VehicleType(id="rv", color="1,0,0")


@dataclass(frozen=True)
class Semantics:
    """Per-run constants both backends must agree on."""

    step_length: float = 1.0  # s, simulation step
    control_zone_length: float = DEFAULT_CONTROL_ZONE_LENGTH  # m
    waiting_speed: float = WAITING_SPEED_THRESHOLD  # m/s
    hv: VehicleType = field(default_factory=lambda: HUMAN)
    rv: VehicleType = field(default_factory=lambda: ROBOT)

    def validate(self) -> None:
        if not (0 < self.step_length <= 5):
            raise ValueError(f"step_length must be in (0, 5] s, got {self.step_length!r}")
        if not (0 < self.control_zone_length <= 500):
            raise ValueError(f"control_zone_length must be in (0, 500] m, got {self.control_zone_length!r}")
        self.hv.validate()
        self.rv.validate()
