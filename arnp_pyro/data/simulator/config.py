"""The simulator's settings (:class:`SimConfig`), its traffic regimes and the record of one
simulated world (:class:`World`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..schema import (
    LANE_WIDTH,
)


@dataclass(frozen=True)
class Regime:
    n_lanes: int
    lane_speed: tuple[float, float]  # uniform range of the origin lane's mean speed (m/s)
    left_gain: tuple[float, float]  # mean, sd of (left lane - own lane) mean speed
    right_gain: tuple[float, float]  # mean, sd of (right lane - own lane) mean speed
    osc_amplitude: tuple[float, float]  # stop-and-go amplitude range (m/s)
    osc_period: tuple[float, float]  # s
    site: str


REGIMES = {
    "i80": Regime(6, (4.5, 9.5), (0.8, 0.8), (-0.2, 0.8), (0.5, 2.5), (25.0, 70.0), "sim-i80"),
    "us101": Regime(
        5, (11.5, 17.0), (0.8, 1.0), (-0.3, 1.0), (0.2, 1.2), (30.0, 90.0), "sim-us101"
    ),
}


@dataclass
class SimConfig:
    """Simulator settings; constructor keywords equal the keys of a saved config."""

    n_scenarios: int = 200
    seed: int = 0
    regime: str = "i80"
    # settings that replace the regime's where given (``arnp simulate --like`` fits them to a
    # real set): the lane width (m), the range of the origin lane's mean speed (m/s), the number
    # of lanes (0: the regime's) and a factor on every driver's IDM time headway (the gaps)
    lane_width: float = LANE_WIDTH
    lane_speed: tuple[float, float] | None = None
    n_lanes: int = 0
    headway_scale: float = 1.0
    keep_fraction: float = 40 / 205  # the real I-80 set: 40 keeps beside 165 changes
    left_fraction: float = 0.75  # of the changes: 124 left, 41 right in the real I-80 set
    noise: bool = False  # NGSIM-like measurement noise
    noise_x_sd: float = 0.08  # m
    noise_y_sd: float = 0.25  # m
    lc_duration_median: float = 8.0  # s, duration of the quintic move at 7.5 m/s
    lc_duration_sigma: float = 0.42  # lognormal sigma
    duration_speed_exponent: float = -0.25  # duration ~ (speed / 7.5 m/s) ** exponent
    asymmetry_sigma: float = 0.25  # lognormal sigma of the time-warp exponent of the profile
    p_two_phase: float = 0.2  # the move pauses part-way
    p_abort: float = 0.1  # an aborted attempt (towards the target lane and back) comes first
    drift_max: float = 0.6  # m, largest drift towards the marking before the move
    final_offset_sd: float = 0.15  # m, where in the target lane the move ends (off its centre)
    final_offset_mean: float = 0.0  # m past the target lane's centre, along the change (< 0: short)
    # the change's pace varies along the way: its clock runs at exp(u - sd^2 / 2) times real time,
    # u an Ornstein-Uhlenbeck process with this stationary s.d. and correlation time (0: one
    # smooth profile). Meant to keep a history from fixing the rest of the move; measured, the
    # history still reads the pace (README, "What the history leaves unexplained")
    progress_rate_sd: float = 0.0
    progress_rate_tau_s: float = 1.5
    # the move's second half (from its peak lateral speed to the end) lasts its unvaried length
    # times exp(sd * N(0, 1)), drawn apart from everything else, so the first half does not fix
    # the second (0: one profile). Clipped to 0.85-1.33 (plain quintic) where the finish would
    # speed up again or overshoot, so it adds little: measured in the README ("two halves")
    finish_ratio_sd: float = 0.0
    # a correction after the crossing: from the instant the ego crosses the marking, its lateral
    # position moves by N(settle_mean, settle_sd) m along the change (< 0: back towards the
    # origin lane) over a minimum-jerk profile of settle_min_s..settle_max_s seconds, drawn
    # apart from everything else, so the history up to the crossing cannot tell it (0: the
    # move ends where it was aimed from its start). Real changes keep moving after the
    # crossing in ways their start does not fix (``stats.after_crossing_motion``)
    settle_mean: float = 0.0
    settle_sd: float = 0.0
    settle_min_s: float = 2.0
    settle_max_s: float = 5.0
    # when the correction starts: "crossing" (the instant the ego crosses the marking) or
    # "move" (at a time drawn uniformly over the first half of the move, so that it can act
    # before the crossing, and move the crossing itself)
    settle_start: str = "crossing"
    # the move starts where and as the ego is moving: its drift goes on, fading as the move
    # takes over, and its weaving fades from full to 0.3 of itself over the move. False: the
    # earlier simulator, where at the move's start the ego stops drifting at once and its
    # weaving offset is counted 1.3 times, a jump of lateral speed (an acceleration spike of up
    # to several m/s^2 that no real I-80 track shows: ``stats.samples``'s peak lateral
    # acceleration). Off by default so the simulated tables made before it stay reproducible
    smooth_start: bool = False
    # a change given up part-way (drawn apart from everything else): the ego moves
    # abandon_min..abandon_max of the way to the target lane's centre, holds for 0.5-3 s, and
    # goes back to where it started with probability abandon_p_back (else it stays there, astride
    # or short of the marking). Its t = 0 is the instant it is half-way to where it stops, in
    # place of the crossing, and it keeps its lane for the traffic around it. Real I-80 files
    # label such sequences lane changes: 16 of their 165 move under half a lane
    p_abandon: float = 0.0
    abandon_min: float = 0.25
    abandon_max: float = 0.5
    abandon_p_back: float = 0.5
    # m/s, in-lane weaving (OU lateral speed) of the median driver: real I-80 lane keeps have a
    # lateral-velocity s.d. of 0.026 m/s, matched by 0.02 (0.06 gave 0.079)
    weave_sd_median: float = 0.02
    weave_sd_sigma: float = 0.5  # lognormal spread of the weaving size across drivers
    truck_fraction: float = 0.06
    p_courteous: float = 0.5
    p_assertive: float = 0.25
    p_no_front: float = 0.05
    p_no_following: float = 0.05
    vehicles_per_lane: int = 11  # side lanes; the ego's lane has up to 3 ahead and 3 behind
    before_s: float = 10.0
    after_s: float = 10.0
    sim_seconds: float = 70.0

    def __post_init__(self):
        if self.lane_speed is not None:  # a saved config holds a list
            self.lane_speed = tuple(float(v) for v in self.lane_speed)
            if len(self.lane_speed) != 2 or not 0.5 <= self.lane_speed[0] <= self.lane_speed[1]:
                raise ValueError(
                    f"lane_speed must be (low, high) with 0.5 <= low <= high, got {self.lane_speed}"
                )
        if not 2.5 <= self.lane_width <= 5.0:
            raise ValueError(f"lane_width must be in [2.5, 5] m, got {self.lane_width}")
        if self.n_lanes != 0 and not 2 <= self.n_lanes <= 8:
            raise ValueError(f"n_lanes must be 0 (the regime's) or in [2, 8], got {self.n_lanes}")
        if not 0.3 <= self.headway_scale <= 3.0:
            raise ValueError(f"headway_scale must be in [0.3, 3], got {self.headway_scale}")
        if self.regime not in REGIMES:
            raise ValueError(f"regime must be one of {sorted(REGIMES)}, got {self.regime!r}")
        if self.n_scenarios < 1:
            raise ValueError(f"n_scenarios must be >= 1, got {self.n_scenarios}")
        for name in ("left_fraction", "keep_fraction", "p_two_phase", "p_abort", "p_abandon",
                     "abandon_p_back"):  # fmt: skip
            v = getattr(self, name)
            if not 0 <= v <= 1:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if not 0 <= self.progress_rate_sd <= 2.0:
            raise ValueError(f"progress_rate_sd must be in [0, 2], got {self.progress_rate_sd}")
        if not 0 <= self.finish_ratio_sd <= 1.0:
            raise ValueError(f"finish_ratio_sd must be in [0, 1], got {self.finish_ratio_sd}")
        if not abs(self.settle_mean) <= LANE_WIDTH or not 0 <= self.settle_sd <= LANE_WIDTH:
            raise ValueError(
                f"settle_mean must be in [-{LANE_WIDTH}, {LANE_WIDTH}] m and settle_sd in "
                f"[0, {LANE_WIDTH}] m, got {self.settle_mean} and {self.settle_sd}"
            )
        if self.settle_start not in ("crossing", "move"):
            raise ValueError(
                f"settle_start must be 'crossing' or 'move', got {self.settle_start!r}"
            )
        if not 0 < self.settle_min_s <= self.settle_max_s:
            raise ValueError(
                "settle_min_s and settle_max_s must satisfy 0 < settle_min_s <= settle_max_s, "
                f"got {self.settle_min_s} and {self.settle_max_s}"
            )
        if not 0 < self.abandon_min <= self.abandon_max < 1:
            raise ValueError(
                "abandon_min and abandon_max must satisfy 0 < abandon_min <= abandon_max < 1, "
                f"got {self.abandon_min} and {self.abandon_max}"
            )
        if not self.progress_rate_tau_s > 0:
            raise ValueError(f"progress_rate_tau_s must be > 0, got {self.progress_rate_tau_s}")
        if not abs(self.final_offset_mean) <= 0.5 * LANE_WIDTH:
            raise ValueError(
                f"final_offset_mean must be in [-{0.5 * LANE_WIDTH}, {0.5 * LANE_WIDTH}] m, "
                f"got {self.final_offset_mean}"
            )
        if not 0 <= self.final_offset_sd <= 0.5 * LANE_WIDTH:
            raise ValueError(
                f"final_offset_sd must be in [0, {0.5 * LANE_WIDTH}] m, got {self.final_offset_sd}"
            )
        if self.vehicles_per_lane < 1:
            raise ValueError(f"vehicles_per_lane must be >= 1, got {self.vehicles_per_lane}")

    def road(self) -> Regime:
        """The regime with this config's replacements (lane speeds, number of lanes)."""
        reg = REGIMES[self.regime]
        return replace(
            reg,
            lane_speed=self.lane_speed or reg.lane_speed,
            n_lanes=self.n_lanes or reg.n_lanes,
        )


@dataclass
class World:
    """Every simulated vehicle of one scenario, over the whole simulation."""

    y: np.ndarray  # [steps, n] front-centre longitudinal position
    v: np.ndarray  # [steps, n]
    a: np.ndarray  # [steps, n]
    x: np.ndarray  # [steps, n] front-centre lateral position
    length: np.ndarray  # [n]
    width: np.ndarray  # [n]
    kind: str  # left, right, keep
    lane_a: int  # origin lane
    lane_b: int  # target lane (= lane_a for a keep)
    n_lanes: int
    ego: int
    crossing_step: int  # the crossing, or the reference instant of a keep
    start_step: int | None
    duration: float
    info: dict
    lane_width: float = LANE_WIDTH

    def lane_ids(self) -> np.ndarray:
        return (np.floor(self.x / self.lane_width) + 1).astype(np.int64)
