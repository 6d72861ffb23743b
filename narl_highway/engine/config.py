"""Engine configuration: tunable run parameters, validated."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from ..semantics import DEFAULT_CONTROL_ZONE_LENGTH, HUMAN, JUNCTION_MODES, ROBOT, WAITING_SPEED_THRESHOLD, VehicleType


#: the right-of-way options of engine revisions 9-10 (before SUMO's junction mechanism was
#: the default): ``make_engine(..., **REVISION_10_JUNCTION_RULES)`` or ``narl validate
#: --light-option KEY=VALUE`` for each. Revision 11's merge fix stays, so Colorado's figures
#: differ a little from revision 10's (CHANGELOG.md)
REVISION_10_JUNCTION_RULES = dict(foe_visibility=0.0, lane_change="none", held_rv_approach="registered",
                                  leave_speed="free", time_to_impatience=0.0, inside_foes="hold",
                                  standing_foes="ignore")


#: the values each right-of-way option takes (the defaults are EngineConfig's), checked by
#: EngineConfig.validate
RULE_CHOICES = {
    "yield_clearance": ("crossing", "link"),
    "leave_speed": ("free", "follow"),
    "foe_arrival": ("current", "accelerating"),
    "inside_foes": ("hold", "hold_link", "follow"),
    "held_rv_approach": ("registered", "none"),
    "lane_change": ("none", "pass_standing"),
    "standing_foes": ("ignore", "request"),
    "minor_links": ("yield_at_line", "state", "wait_point"),
    "merge_speeds": ("ignore", "sumo"),
    "impatient_arrival": ("delay", "sumo"),
    "approach_speed": ("free", "limit"),
    "inside_timing": ("occupancy", "timed"),
    "conflict_timing": ("occupancy", "timed"),
}


@dataclass(frozen=True)
class EngineConfig:
    step_length: float = 1.0  # s
    junction_mode: str = "signal"  # signal | priority | rv, for the controlled intersections
    control_zone_length: float = DEFAULT_CONTROL_ZONE_LENGTH  # m before each controlled stop line
    waiting_speed: float = WAITING_SPEED_THRESHOLD  # m/s
    gap_acceptance: float = 1.0  # s: a yielding vehicle enters only if priority foes arrive at least this long after it has cleared what yield_clearance names (SUMO jmTimegapMinor)
    yield_clearance: str = "link"  # what a yielding vehicle must clear before a priority foe arrives: 'crossing' (the crossing point) | 'link' (the whole link part it decides for, as SUMO's MSLink::blockedByFoe)
    leave_speed: str = "follow"  # a yielding vehicle's speed leaving the link, for its leave time: 'follow' (default, SUMO's adaptLeaveSpeed: capped at the speed it can follow the vehicle ahead with, and the leave time at the mean of arrival and leave speeds, as MSLink::getLeaveTime) | 'free' (accelerating freely; before engine revision 11)
    foe_arrival: str = "current"  # when an approaching priority foe reaches its line: 'current' (at its current speed; foes below 1 m/s not counted) | 'accelerating' (accelerating towards its desired speed, so slow and starting foes count, as SUMO's arrival estimate; measured and not kept: docs/fidelity.md)
    inside_foes: str = "hold_link"  # a foe inside the junction: 'hold' (one short of the crossing point holds a vehicle at its line until it clears the point; before engine revision 11) | 'hold_link' (default: that, and one on a link the vehicle yields to holds it until it has left that link's first internal lane; kept because it agrees with SUMO best on the suite, though SUMO's source registers no approach for a vehicle already inside: docs/fidelity.md, 'foes inside a large junction') | 'follow' (SUMO's internal-lane leaders: the vehicle enters and brakes for it inside, following it or halting short of the crossing point; docs/fidelity.md)
    inside_timing: str = "occupancy"  # a moving foe inside the junction short of the crossing point, at a line: 'occupancy' (default: it holds the vehicle) | 'timed' (it holds the vehicle only if, at its speed, it is still short of clearing the point gap_acceptance s after the vehicle could first reach it, accelerating: SUMO lets a vehicle in behind a foe that is leaving the crossing and has it brake for it inside; the timing of conflict_timing='timed'; docs/fidelity.md)
    minor_links: str = "yield_at_line"  # which links the foe visibility slows a vehicle for (unsignalized): 'yield_at_line' (those that yield to some foe before their wait point) | 'state' (those whose SUMO link state has no priority, as MSLink::havePriority: also a left turn that yields only at its wait point inside, slowed before its line) | 'wait_point' (those of 'yield_at_line' at their line, and a link that yields at its wait point inside approaches that point the same way, as SUMO's internal junction link; docs/fidelity.md)
    foe_visibility: float = 4.5  # m: on a link that yields, a vehicle farther than this from its line approaches as if to halt there even when its way is free (SUMO's foe visibility distance, 4.5 m unless the net sets one: the default); 0 disables it (before engine revision 11; docs/fidelity.md)
    held_rv_approach: str = "none"  # in rv mode, an RV told Stop as a foe of others: 'registered' (before engine revision 11: it counts as approaching its controlled link like any vehicle, by its speed) | 'none' (default: it approaches no link at or beyond its controlled line, as SUMO's vehicle with a stop ahead registers no approach beyond it: no foe yields to it until its Go; docs/fidelity.md)
    lane_change: str = "pass_standing"  # lane changes along an edge: 'none' (a vehicle keeps the lane it entered the edge on; before engine revision 11) | 'pass_standing' (default: a vehicle whose leader stands within 50 m moves to a free neighbouring lane that leads on as far, as SUMO's speed-gain change lets a queued vehicle pass one waiting at a yielding line; engine/lanechange.py, docs/fidelity.md)
    conflict_timing: str = "timed"  # what an entry conflict counts: 'occupancy' (a foe inside short of the crossing point and a threat there; before engine revision 9) | 'timed' (such a foe that is still there when the entering vehicle could first reach the point)
    standing_foes: str = "request"  # a priority foe standing (or slower than 1 m/s) at the front of its lane: 'ignore' (not counted as approaching; before engine revision 11) | 'request' (default: within SUMO's registration reach of its line it counts as arriving, accelerating, as SUMO's vehicle sets its request on the link ahead whatever its speed; not an RV held by its Stop, nor a foe that yields to the vehicle's link too, nor one at a right-before-left junction, where such requests wait in a ring that SUMO breaks; docs/fidelity.md)
    time_to_impatience: float = 300.0  # s stood still (speed < waiting_speed, without a break) after which a yielding vehicle is fully impatient, as SUMO's --time-to-impatience (SUMO's default and the SUMO backend's: 300, the default); 0 disables it (before engine revision 11; docs/fidelity.md)
    merge_speeds: str = "ignore"  # a yielding vehicle merging onto a priority foe's lane ahead of it: 'ignore' (only the arrival window counts) | 'sumo' (also blocked where the foe, braking as SUMO assumes, at its deceleration x the yielding vehicle's impatience, would need more room to stop than the yielding vehicle's leave speed: MSLink::blockedByFoe's unsafeMergeSpeeds; so a vehicle that has stood does not merge ahead of a fast foe; docs/fidelity.md)
    impatient_arrival: str = "delay"  # how an impatient yielding vehicle reckons a priority foe's arrival: 'delay' (a foe that can stop at its comfortable deceleration counts as arriving IMPATIENCE_BRAKING_DELAY s later, in proportion to impatience) | 'sumo' (the foe brakes only at its deceleration x the impatience, each foe on its own, as SUMO's MSLink::computeFoeArrivalTimeBraking: a vehicle that has stood a little gains almost nothing; docs/fidelity.md)
    approach_speed: str = "free"  # speed limits of the lanes ahead: 'free' (a vehicle adapts to a lane's limit only once on it, so a turn is entered at the approach road's speed and the vehicle brakes inside, up to its emergency deceleration) | 'limit' (it slows at its comfortable deceleration to reach each lane ahead at that lane's limit, as SUMO's vehicle reaches a turn at the turn's speed; docs/fidelity.md)
    approach_horizon: float = 200.0  # m: vehicles farther from a link are not counted as approaching it (at 19 m/s: 10 s, more than a minor-road vehicle needs to clear two major streams)
    depart_speed: float = 0.0  # m/s at insertion (SUMO's default departSpeed=0)
    stop_line_margin: float = 0.3  # m: vehicles halt this far before a stop line
    keep_clear: bool = True  # do not enter a junction whose exit lane has no room
    measure_start: float = 500.0  # s: start of the measurement window (the paper's last 1,000 s of 1,500 s)
    measure_end: float | None = None  # s: end of the window (default: the run's duration)
    max_lookahead_lanes: int = 8  # lanes searched ahead for a leader across lane ends
    strategic_lookahead: float = 300.0  # m past an edge's end over which a vehicle prefers the lanes that lead on along its route (SUMO's LC2013 looks 10 s of driving ahead, 20 s for changes to the left: 140-280 m at 50 km/h)
    check_invariants: bool = False  # check the physics invariants after every step (engine/invariants.py); for tests and debugging, slows a run
    hv: VehicleType = field(default_factory=lambda: HUMAN)
    rv: VehicleType = field(default_factory=lambda: ROBOT)

    def validate(self) -> None:
        def positive(name, value, upper=math.inf):
            if not isinstance(value, (int, float)) or not math.isfinite(value) or not (0 < value <= upper):
                raise ValueError(f"engine config: {name} must be a finite number in (0, {upper:g}], got {value!r}")

        positive("step_length", self.step_length, 5.0)
        positive("control_zone_length", self.control_zone_length, 500.0)
        positive("waiting_speed", self.waiting_speed, 5.0)
        positive("gap_acceptance", self.gap_acceptance, 30.0)
        positive("approach_horizon", self.approach_horizon, 1000.0)
        if not (isinstance(self.time_to_impatience, (int, float)) and math.isfinite(self.time_to_impatience)
                and 0 <= self.time_to_impatience <= 1e5):
            raise ValueError("engine config: time_to_impatience must be a finite number of seconds in [0, 100000] "
                             f"(0 disables impatience), got {self.time_to_impatience!r}")
        positive("strategic_lookahead", self.strategic_lookahead, 5000.0)
        if not (isinstance(self.foe_visibility, (int, float)) and 0 <= self.foe_visibility <= 100):
            raise ValueError(f"engine config: foe_visibility must be a distance in [0, 100] m (0 disables it), "
                             f"got {self.foe_visibility!r}")
        for name, choices in RULE_CHOICES.items():
            value = getattr(self, name)
            if value not in choices:
                allowed = " or ".join((", ".join(f"'{c}'" for c in choices[:-1]), f"'{choices[-1]}'"))
                raise ValueError(f"engine config: {name} must be {allowed}, got {value!r}")
        if self.junction_mode not in JUNCTION_MODES:
            raise ValueError(f"engine config: junction_mode must be one of {JUNCTION_MODES}, got {self.junction_mode!r}")
        if not (math.isfinite(self.depart_speed) and self.depart_speed >= 0):
            raise ValueError(f"engine config: depart_speed must be >= 0, got {self.depart_speed!r}")
        if not (math.isfinite(self.measure_start) and self.measure_start >= 0):
            raise ValueError(f"engine config: measure_start must be >= 0, got {self.measure_start!r}")
        self.hv.validate()
        self.rv.validate()

    @property
    def net_variant(self) -> str:
        return "signalized" if self.junction_mode == "signal" else "unsignalized"
