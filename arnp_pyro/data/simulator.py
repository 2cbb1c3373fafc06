"""A lane-change traffic simulator: the built-in, download-free data set.

Each scenario is a small two-lane world (the ego's lane and the target lane) around one lane
change, simulated at 10 Hz and cut to -10 s .. +10 s around the instant the ego's front centre
crosses the lane marking (201 frames), in the scenario schema of :mod:`arnp_pyro.data.schema`.

Model
-----
* Longitudinal motion: the Intelligent Driver Model (Treiber, Hennecke & Helbing 2000),
  ``a = a_max [1 - (v/v0)^4 - (s*/s)^2]``, ``s* = s0 + max(0, vT + v dv / (2 sqrt(a_max b)))``,
  with per-driver parameters (v0, T, s0, a_max, b) and Ornstein-Uhlenbeck acceleration noise.
  Each lane's head vehicle tracks a lane speed profile with stop-and-go oscillations.
* Decision: after the intention time the ego evaluates the gap it is beside with a MOBIL-style
  rule (Kesting, Treiber & Helbing 2007): safety (the new follower's braking must stay above
  ``-b_safe`` for both the ego and its new follower, with ``b_safe`` growing while the driver
  waits; both gaps above ``s_min``) and incentive
  ``a_e' - a_e + p (a_f' - a_f) > a_th - u(t)``,
  where the urgency ``u`` grows with time since the intention (the change is mandatory).
* Reactions: a courteous target-lane follower yields once the ego signals (it treats the ego as a
  relaxed leader), an assertive one closes the gap (shorter time headway) for 5 s; once the ego
  moves over the follower brakes for it; the ego brakes for the tighter of its old and new
  leaders until it crosses, then follows its new leader; the old follower closes up.
* Lateral motion: a minimum-jerk (quintic) profile of lognormal duration, from the ego's lateral
  position to the target lane centre plus an in-lane offset; every vehicle wanders in its lane
  (an Ornstein-Uhlenbeck lateral offset).
* Vehicles: cars and a few trucks (longer, wider, slower to accelerate).
* Regimes: ``i80`` congested (lane speeds about 4-11 m/s, strong oscillations) and ``us101``
  (about 11-18 m/s).
* Optional measurement noise like NGSIM's video tracking: correlated position noise, with
  velocities and accelerations recomputed from the noisy positions by finite differences.

Everything is deterministic for ``seed``; scenario ``i`` depends only on ``(seed, i)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from .neighbours import FrameIndex, extract_event
from .schema import DT, ScenarioSet

__all__ = [
    "SimConfig",
    "REGIMES",
    "LANE_WIDTH",
    "simulate",
    "simulate_world",
    "simulate_worlds",
    "World",
    "world_states",
]

LANE_WIDTH = 3.66  # m (12 ft, the NGSIM sites' lane width)


@dataclass(frozen=True)
class Regime:
    n_lanes: int
    lane_speed: tuple[float, float]  # uniform range of the origin lane's mean speed (m/s)
    target_speed_gain: tuple[float, float]  # mean, sd of (target - origin) speed for left changes
    osc_amplitude: tuple[float, float]  # stop-and-go amplitude range (m/s)
    osc_period: tuple[float, float]  # s
    site: str


REGIMES = {
    "i80": Regime(6, (4.5, 9.5), (0.8, 0.8), (0.5, 2.5), (25.0, 70.0), "sim-i80"),
    "us101": Regime(5, (11.5, 17.0), (0.8, 1.0), (0.2, 1.2), (30.0, 90.0), "sim-us101"),
}


@dataclass
class SimConfig:
    """Simulator settings; constructor keywords equal the keys of a saved config."""

    n_scenarios: int = 200
    seed: int = 0
    regime: str = "i80"
    left_fraction: float = 0.75  # the real I-80 set has 124 left and 41 right changes
    noise: bool = False  # NGSIM-like measurement noise
    noise_x_sd: float = 0.08  # m
    noise_y_sd: float = 0.25  # m
    lc_duration_median: float = 8.5  # s, quintic duration; 10-90 % shift takes 0.507 of it
    lc_duration_sigma: float = 0.38  # lognormal sigma
    truck_fraction: float = 0.06
    p_courteous: float = 0.5
    p_assertive: float = 0.25
    p_no_front: float = 0.05
    p_no_following: float = 0.05
    before_s: float = 10.0
    after_s: float = 10.0
    sim_seconds: float = 70.0

    def __post_init__(self):
        if self.regime not in REGIMES:
            raise ValueError(f"regime must be one of {sorted(REGIMES)}, got {self.regime!r}")
        if self.n_scenarios < 1:
            raise ValueError(f"n_scenarios must be >= 1, got {self.n_scenarios}")
        if not 0 <= self.left_fraction <= 1:
            raise ValueError(f"left_fraction must be in [0, 1], got {self.left_fraction}")


@dataclass
class World:
    """Every simulated vehicle of one scenario, over the whole simulation."""

    y: np.ndarray  # [steps, n] front-centre longitudinal position
    v: np.ndarray  # [steps, n]
    a: np.ndarray  # [steps, n]
    x: np.ndarray  # [steps, n] front-centre lateral position
    length: np.ndarray  # [n]
    width: np.ndarray  # [n]
    lane_a: int
    lane_b: int
    ego: int
    crossing_step: int
    start_step: int
    duration: float
    info: dict

    def lane_ids(self) -> np.ndarray:
        return (np.floor(self.x / LANE_WIDTH) + 1).astype(np.int64)


def _idm(v, v0, T, s0, amax, b, gap, dv):
    s_star = s0 + np.maximum(0.0, v * T + v * dv / (2.0 * np.sqrt(amax * b)))
    return amax * (1.0 - (v / np.maximum(v0, 0.1)) ** 4 - (s_star / np.maximum(gap, 0.1)) ** 2)


def _quintic(tau):
    tau = np.clip(tau, 0.0, 1.0)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def simulate_world(cfg: SimConfig, index: int, attempt: int = 0) -> World | None:
    """Simulate scenario ``index``; ``None`` when no lane change fitted in the window."""
    reg = REGIMES[cfg.regime]
    rng = np.random.default_rng([cfg.seed, index, attempt])
    steps = int(round(cfg.sim_seconds / DT)) + 1
    left = rng.random() < cfg.left_fraction
    if left:
        lane_a = int(rng.integers(2, reg.n_lanes + 1))
        lane_b = lane_a - 1
    else:
        lane_a = int(rng.integers(1, reg.n_lanes))
        lane_b = lane_a + 1
    v_a = rng.uniform(*reg.lane_speed)
    gain = rng.normal(*reg.target_speed_gain) if left else rng.normal(0.0, 0.8)
    v_b = max(1.5, v_a + gain)

    # vehicles: origin lane [head, front, EGO, following, following2], target lane n_b vehicles
    has_front = rng.random() >= cfg.p_no_front
    has_follow = rng.random() >= cfg.p_no_following
    origin_ahead = 2 if has_front else 0
    origin_behind = 2 if has_follow else 0
    n_b = 14
    n = origin_ahead + 1 + origin_behind + n_b
    ego = origin_ahead
    lane = np.array([0] * (origin_ahead + 1 + origin_behind) + [1] * n_b)  # 0 origin, 1 target

    truck = rng.random(n) < cfg.truck_fraction
    truck[ego] = rng.random() < cfg.truck_fraction / 2
    length = np.where(
        truck, rng.uniform(10.0, 18.0, n), np.clip(rng.normal(4.6, 0.45, n), 3.6, 6.0)
    )
    width = np.where(truck, rng.uniform(2.4, 2.6, n), np.clip(rng.normal(1.85, 0.12, n), 1.5, 2.2))
    T = rng.uniform(1.0, 1.9, n) * np.where(truck, 1.3, 1.0)
    s0 = rng.uniform(1.5, 3.0, n)
    amax = rng.uniform(0.8, 1.6, n) * np.where(truck, 0.6, 1.0)
    bcomf = rng.uniform(1.5, 2.5, n)
    v0 = np.where(lane == 0, v_a, v_b) * rng.uniform(1.25, 1.6, n) + 2.0

    # lane speed profiles with stop-and-go oscillation and OU variation (head vehicles track them)
    t = np.arange(steps) * DT
    prof = np.zeros((2, steps))
    for k, vm in enumerate((v_a, v_b)):
        amp = rng.uniform(*reg.osc_amplitude)
        per = rng.uniform(*reg.osc_period)
        ph = rng.uniform(0, 2 * np.pi)
        ou = np.zeros(steps)
        for i in range(1, steps):
            ou[i] = ou[i - 1] * (1 - DT / 8.0) + 0.6 * np.sqrt(2 * DT / 8.0) * rng.normal()
        prof[k] = np.maximum(0.5, vm + amp * np.sin(2 * np.pi * t / per + ph) + ou)

    # initial positions: equilibrium gaps s = s0 + vT + exponential slack
    y = np.zeros(n)
    v = np.where(lane == 0, prof[0, 0], prof[1, 0]) * rng.uniform(0.95, 1.05, n)
    order_a = list(range(origin_ahead + 1 + origin_behind))  # front to back
    pos = 0.0
    for i in order_a:
        if i == ego:
            y[i] = 0.0
            continue
    # place relative to the ego
    for k in range(ego - 1, -1, -1):  # ahead
        nxt = k + 1
        y[k] = y[nxt] + length[k] + s0[nxt] + v[nxt] * T[nxt] + rng.exponential(6.0)
    for k in range(ego + 1, origin_ahead + 1 + origin_behind):  # behind
        y[k] = y[k - 1] - length[k - 1] - s0[k] - v[k] * T[k] - rng.exponential(6.0)
    idx_b = np.arange(n - n_b, n)
    pos = rng.uniform(40.0, 110.0) + (v_a - v_b) * 25.0  # the target platoon drifts past the ego
    for j, k in enumerate(idx_b):
        if j == 0:
            y[k] = pos
        else:
            prev = idx_b[j - 1]
            y[k] = y[prev] - length[prev] - s0[k] - v[k] * T[k] - rng.exponential(7.0)

    lateral_centre = np.where(lane == 0, lane_a - 0.5, lane_b - 0.5) * LANE_WIDTH
    wander = np.zeros(n)
    xs = np.zeros((steps, n))
    ys = np.zeros((steps, n))
    vs = np.zeros((steps, n))
    acc = np.zeros((steps, n))
    xi = np.zeros(n)  # OU acceleration noise
    tau_xi, sd_xi = 1.0, 0.15
    tau_w, sd_w = 4.0, 0.12

    t_int = rng.uniform(18.0, 32.0)  # intention time (s of simulation)
    politeness = rng.uniform(0.0, 0.5)
    b_safe = rng.uniform(1.0, 2.0)
    a_th, urgency_rate, s_min = 0.1, 0.12, 2.0
    duration = float(np.exp(np.log(cfg.lc_duration_median) + cfg.lc_duration_sigma * rng.normal()))
    duration = float(np.clip(duration, 3.0, 20.0))
    reaction = rng.random()
    style = (
        "courteous"
        if reaction < cfg.p_courteous
        else ("assertive" if reaction < cfg.p_courteous + cfg.p_assertive else "neutral")
    )
    final_offset = rng.normal(0.0, 0.15)

    started = None  # step of manoeuvre start
    crossed = None
    x_start = 0.0
    ego_lane_now = 0  # lane the ego counts as being in for leaders
    marking = (min(lane_a, lane_b)) * LANE_WIDTH  # boundary between the two lanes

    def leader_of(i, members):
        """Nearest vehicle ahead of i among members (index or -1) and its gap, dv."""
        # the nearest front ahead of i's front; an overlapping vehicle gives a negative gap
        ahead = members[y[members] > y[i]]
        ahead = ahead[ahead != i]
        if len(ahead) == 0:
            return -1, np.inf, 0.0
        j = ahead[np.argmin(y[ahead])]
        return j, y[j] - length[j] - y[i], v[i] - v[j]

    def follower_of(i, members):
        behind = members[y[members] < y[i]]
        behind = behind[behind != i]
        if len(behind) == 0:
            return -1, np.inf
        j = behind[np.argmax(y[behind])]
        return j, y[i] - length[i] - y[j]

    for k in range(steps):
        tk = k * DT
        # --- lateral positions
        wander += -wander * DT / tau_w + sd_w * np.sqrt(2 * DT / tau_w) * rng.normal(size=n)
        xk = lateral_centre + wander
        if started is not None:
            tau = (tk - started * DT) / duration
            target_x = (lane_b - 0.5) * LANE_WIDTH + final_offset
            xk[ego] = x_start + (target_x - x_start) * _quintic(tau) + 0.3 * wander[ego]
        xs[k] = xk
        if crossed is None and started is not None:
            if (lane_b < lane_a and xk[ego] < marking) or (lane_b > lane_a and xk[ego] >= marking):
                crossed = k
                ego_lane_now = 1

        # --- longitudinal accelerations (IDM per lane)
        a = np.zeros(n)
        for ln in (0, 1):
            members = np.flatnonzero(lane == ln)
            if ln == 0 and ego_lane_now == 1:
                members = members[members != ego]
            if ln == 1 and ego_lane_now == 1:
                members = np.append(members, ego)
            if len(members) == 0:
                continue
            m = members[np.argsort(-y[members], kind="stable")]  # front to back
            head = m[0]
            a[head] = np.clip((prof[ln, k] - v[head]) / 1.5, -3.0, amax[head])
            if len(m) > 1:
                i, j = m[1:], m[:-1]
                a[i] = _idm(
                    v[i],
                    v0[i],
                    T[i],
                    s0[i],
                    amax[i],
                    bcomf[i],
                    y[j] - length[j] - y[i],
                    v[i] - v[j],
                )
        origin_members = np.flatnonzero(lane == 0)
        target_members = np.flatnonzero(lane == 1)
        if ego_lane_now == 0:
            # target-lane follower beside the ego reacts to the signal / the manoeuvre
            f, gap_f = follower_of(ego, target_members)
            if f >= 0 and tk >= t_int:
                dv = v[f] - v[ego]
                if started is not None:
                    a[f] = min(a[f], _idm(v[f], v0[f], T[f], s0[f], amax[f], bcomf[f], gap_f, dv))
                elif style == "courteous":
                    a[f] = min(
                        a[f],
                        _idm(v[f], v0[f], 0.5 * T[f], 0.5 * s0[f], amax[f], bcomf[f], gap_f, dv),
                    )
                elif style == "assertive" and tk < t_int + 5.0:  # closes the gap for a while
                    lj, lgap, ldv = leader_of(f, target_members)
                    if lj >= 0:
                        a[f] = _idm(v[f], v0[f], 0.6 * T[f], s0[f], amax[f], bcomf[f], lgap, ldv)
            if started is not None:
                # ego brakes for the tighter of old and new leader until it crosses
                lj, lgap, ldv = leader_of(ego, np.append(target_members, ego))
                if lj >= 0:
                    a[ego] = min(
                        a[ego],
                        _idm(v[ego], v0[ego], T[ego], s0[ego], amax[ego], bcomf[ego], lgap, ldv),
                    )
            elif tk >= t_int:
                # MOBIL-style decision on the gap beside the ego
                lj, lgap, ldv = leader_of(ego, np.append(target_members, ego))
                f, gap_f = follower_of(ego, target_members)
                a_new = (
                    _idm(v[ego], v0[ego], T[ego], s0[ego], amax[ego], bcomf[ego], lgap, ldv)
                    if lj >= 0
                    else amax[ego]
                )
                if f >= 0:
                    a_f_new = _idm(
                        v[f], v0[f], T[f], s0[f], amax[f], bcomf[f], gap_f, v[f] - v[ego]
                    )
                    a_f_old = a[f]
                else:
                    a_f_new = a_f_old = 0.0
                # neither the ego nor its new follower may brake harder than b_safe, which
                # grows as the driver waits (tighter gaps are accepted over time)
                b_eff = b_safe + 0.1 * (tk - t_int)
                safe = lgap > s_min and gap_f > s_min and a_f_new > -b_eff and a_new > -b_eff
                incentive = a_new - a[ego] + politeness * (a_f_new - a_f_old)
                if safe and incentive > a_th - urgency_rate * (tk - t_int):
                    started = k
                    x_start = xk[ego]

        # hard safety: never drive into the leader
        xi += -xi * DT / tau_xi + sd_xi * np.sqrt(2 * DT / tau_xi) * rng.normal(size=n)
        a = np.clip(a + xi, -6.0, 3.0)
        a = np.where(v + a * DT < 0, -v / DT, a)
        ys[k], vs[k], acc[k] = y, v, a
        y = y + v * DT + 0.5 * a * DT**2
        v = np.maximum(0.0, v + a * DT)
        del origin_members

    before = int(round(cfg.before_s / DT))
    after = int(round(cfg.after_s / DT))
    if crossed is None or crossed - before < 0 or crossed + after >= steps:
        return None
    return World(
        y=ys,
        v=vs,
        a=acc,
        x=xs,
        length=length,
        width=width,
        lane_a=lane_a,
        lane_b=lane_b,
        ego=ego,
        crossing_step=crossed,
        start_step=started,
        duration=duration,
        info={
            "direction": "left" if left else "right",
            "style": style,
            "has_front": bool(has_front),
            "has_following": bool(has_follow),
            "truck_ego": bool(truck[ego]),
            "intention_s": t_int,
        },
    )


def _add_noise(x, cfg: SimConfig, rng, sd):
    """AR(1)-correlated tracking noise along time (axis 0)."""
    e = np.zeros_like(x)
    rho = 0.8
    w = rng.normal(size=x.shape) * sd * np.sqrt(1 - rho**2)
    e[0] = rng.normal(size=x.shape[1:]) * sd
    for k in range(1, len(x)):
        e[k] = rho * e[k - 1] + w[k]
    return x + e


def world_states(world: World, cfg: SimConfig, index: int) -> dict[str, np.ndarray]:
    """x, y, vx, vy, ax, ay of every vehicle [steps, n] (noise added when configured)."""
    x, y = world.x, world.y
    vx = np.gradient(x, DT, axis=0)
    ax = np.gradient(vx, DT, axis=0)
    vy, ay = world.v, world.a
    if cfg.noise:
        rng = np.random.default_rng([cfg.seed, index, 10_000])
        x = _add_noise(x, cfg, rng, cfg.noise_x_sd)
        y = _add_noise(y, cfg, rng, cfg.noise_y_sd)
        vx = np.gradient(x, DT, axis=0)
        vy = np.gradient(y, DT, axis=0)
        ax = np.gradient(vx, DT, axis=0)
        ay = np.gradient(vy, DT, axis=0)
    return {"x": x, "y": y, "vx": vx, "vy": vy, "ax": ax, "ay": ay}


def _scenario_frames(world: World, cfg: SimConfig, index: int, sid: str) -> pd.DataFrame:
    st = world_states(world, cfg, index)
    steps, n = world.x.shape
    before = int(round(cfg.before_s / DT))
    after = int(round(cfg.after_s / DT))
    lanes = (np.floor(st["x"] / LANE_WIDTH) + 1).astype(np.int64)
    lanes[:, world.ego] = world.lane_ids()[:, world.ego]  # crossing from the true position
    k = np.arange(world.crossing_step - before, world.crossing_step + after + 1)
    vid = np.broadcast_to(np.arange(n), (len(k), n)).ravel()
    fr = np.broadcast_to(k[:, None], (len(k), n)).ravel()
    vals = np.stack(
        [
            st["x"][k],
            st["y"][k],
            st["vx"][k],
            st["vy"][k],
            st["ax"][k],
            st["ay"][k],
            np.broadcast_to(world.length, (len(k), n)),
            np.broadcast_to(world.width, (len(k), n)),
        ],
        axis=-1,
    ).reshape(-1, 8)
    index_ = FrameIndex(vid, fr, lanes[k].ravel(), vals)
    t = (k - world.crossing_step) * DT
    return extract_event(index_, world.ego, world.lane_a, world.lane_b, k, np.round(t, 6), sid)


def simulate_worlds(cfg: SimConfig, progress: bool = False) -> tuple[list[tuple[str, World]], int]:
    """Whole simulated worlds (every vehicle, whole simulation) with their scenario ids."""
    from tqdm.auto import tqdm

    worlds, rejected = [], 0
    for i in tqdm(range(cfg.n_scenarios), disable=not progress, desc="simulating", unit="scen"):
        world = None
        for attempt in range(50):
            world = simulate_world(cfg, i, attempt)
            if world is not None:
                break
            rejected += 1
        if world is None:
            raise RuntimeError(f"scenario {i}: no lane change in 50 attempts (regime {cfg.regime})")
        worlds.append((f"sim-{cfg.regime}-s{cfg.seed}-{i:05d}", world))
    return worlds, rejected


def simulate(cfg: SimConfig | None = None, progress: bool = False, **kwargs) -> ScenarioSet:
    """Simulate ``cfg.n_scenarios`` lane changes; keywords override fields of ``cfg``."""
    cfg = SimConfig(**{**(asdict(cfg) if cfg else {}), **kwargs})
    worlds, rejected = simulate_worlds(cfg, progress)
    frames, rows = [], []
    for i, (sid, world) in enumerate(worlds):
        frames.append(_scenario_frames(world, cfg, i, sid))
        rows.append(
            {
                "scenario_id": sid,
                "direction": world.info["direction"],
                "source": "simulator",
                "site": REGIMES[cfg.regime].site,
                "split": "",
                "lc_duration_s": world.duration,
                "reaction": world.info["style"],
                "maneuver_start_t": (world.start_step - world.crossing_step) * DT,
                "intention_t": world.info["intention_s"] - world.crossing_step * DT,
            }
        )
    meta = {
        "generator": "arnp_pyro.data.simulator",
        "config": asdict(cfg),
        "rejected_attempts": rejected,
    }
    return ScenarioSet(pd.concat(frames, ignore_index=True), pd.DataFrame(rows), meta)
