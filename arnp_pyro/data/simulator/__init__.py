"""A lane-change traffic simulator: the built-in, download-free data set.

Each scenario is a world of up to three lanes (the ego's lane and both adjacent lanes, where the
road has them), every lane populated, simulated at 10 Hz and cut to -10 s .. +10 s around the
instant the ego's front centre crosses the lane marking (201 frames), in the agent-track schema
of :mod:`arnp_pyro.data.schema`. The ego changes to the left, to the right, or keeps its lane
(about the real I-80 shares: 124 left, 41 right, 40 keeps); for a keep, t = 0 is a reference
instant drawn like a crossing time. So the intention is something a model has to infer.

Model
-----
* Longitudinal motion: the Intelligent Driver Model (Treiber, Hennecke & Helbing 2000),
  ``a = a_max [1 - (v/v0)^4 - (s*/s)^2]``, ``s* = s0 + max(0, vT + v dv / (2 sqrt(a_max b)))``,
  with per-driver parameters and Ornstein-Uhlenbeck acceleration noise, one vectorised step for
  every vehicle of every lane. Each lane's head vehicle tracks a lane speed profile with
  stop-and-go oscillations.
* Decision: after the intention time the ego evaluates the gap beside it with a MOBIL-style rule
  (Kesting, Treiber & Helbing 2007): safety (neither the ego nor its new follower brakes harder
  than ``b_safe``, which grows while the driver waits; both gaps above ``s_min``) and incentive
  ``a_e' - a_e + p (a_f' - a_f) > a_th - u(t)`` with an urgency ``u`` growing with time.
* Reactions: a courteous target-lane follower yields once the ego signals, an assertive one
  closes the gap for 5 s; once the ego moves over the follower brakes for it; the ego brakes for
  the tighter of its old and new leaders until it crosses.
* Lateral motion, with the variability real drivers show (calibrated against the real I-80
  changes, see ``tests/test_simulator.py``): a minimum-jerk (quintic) move whose time axis is
  warped (asymmetric profiles: the peak speed early or late), sometimes in two phases with a
  pause between them; a drift towards the marking before the move; durations lognormal and
  shorter at higher speed; aborted attempts (a move towards the target lane and back before the
  real change); where in the target lane the change ends (``final_offset_mean``,
  ``final_offset_sd``); optionally a pace that varies along the move (``progress_rate_sd``: the
  quintic runs on a clock whose rate is log-Ornstein-Uhlenbeck); optionally a second half of the
  move (from the peak lateral speed on) whose length is drawn apart from the first
  (``finish_ratio_sd``); optionally a correction after the crossing, drawn apart from the move
  (``settle_mean``, ``settle_sd``: the ego goes on further, stops shorter, or turns back);
  optionally changes given up part-way (``p_abandon``: the ego stops short of the marking,
  holds, and may go back); optionally a move that starts as the ego is moving
  (``smooth_start``: no jump of lateral speed when the drift hands over to the move); and
  in-lane weaving of every
  driver (a smooth offset: an Ornstein-Uhlenbeck lateral speed, integrated and pulled back to
  the lane centre, its size varying by driver).
* Vehicles: cars and a few trucks (longer, wider, slower to accelerate).
* Regimes: ``i80`` congested (lane speeds about 4-11 m/s, strong oscillations) and ``us101``
  (about 11-18 m/s).
* Optional measurement noise like NGSIM's video tracking: correlated position noise, with
  velocities and accelerations recomputed from the noisy positions by backward differences.

Velocities and accelerations in the output are backward differences (a frame's value uses that
frame and earlier ones only). Everything is deterministic for ``seed``; scenario ``i`` depends
only on ``(seed, i)``.
"""

from ..schema import LANE_WIDTH
from .batch import simulate_worlds
from .config import REGIMES, Regime, SimConfig, World
from .run import simulate, simulate_to
from .tracks import world_states, world_tracks
from .world import simulate_world

__all__ = [
    "SimConfig",
    "Regime",
    "REGIMES",
    "LANE_WIDTH",
    "simulate",
    "simulate_to",
    "simulate_world",
    "simulate_worlds",
    "World",
    "world_states",
    "world_tracks",
]
