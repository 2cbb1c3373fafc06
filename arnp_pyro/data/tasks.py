"""Learning tasks of the paper (section III): windows of neighbour states -> ego offsets.

A *task* is one scenario at one forecast time t0. With ``dt`` the frame period (0.1 s, or more
after downsampling):

* context points: the frames t0 - history .. t0 (``Nc = history/dt + 1``), targets: the frames
  t0 + dt .. t0 + horizon (``Nt = horizon/dt``);
* the input of a point at frame t is the window of its last ``L`` frames (x̄_t of the paper), each
  frame holding ``F`` features (see :data:`FEATURE_NAMES`): for each of the eight neighbour slots
  of :mod:`arnp_pyro.data.neighbours` the vehicle's position relative to the ego's position *at
  t0* (a frame fixed at t0, never the ego's position at a target time), its velocity and a
  presence flag; the ego's own states (never after t0); and the frame's time relative to t0
  divided by the horizon;
* the output y_t is the ego's (lateral, longitudinal) position minus its position at t0.

Roles are computed here from the agent tracks, by protocol:

* ``causal`` (the deployable forecast): the side grid, own-lane front/following and left/right
  front/alongside/following, assigned at every frame up to t0 from that frame's states; every
  frame after t0 is masked. No input names or depends on the lane the ego will enter, and lane
  keeping is evaluated here.
* ``paper`` (the paper's conditional setting): the LC_NGSIM roles (origin-lane front/following,
  target-lane front/alongside/following) **chosen at t0** from the states at t0, and those same
  vehicles followed through every window frame: their observed futures enter the target windows,
  never a role re-assigned from where the ego is later. This protocol uses the target lane (the
  paper's setting), so it runs on lane changes only. LC_NGSIM ``.mat`` files, whose five vehicles
  the data set fixed, are used as given, and refuse ``causal``.

Ego features are used in ``causal`` and where the data has no neighbours
(``ego_features='auto'``); in ``paper`` with neighbours the input is the neighbours alone, as in
the paper.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch

from arnp_pyro.data.scenario_set import ScenarioFolder, ScenarioSet
from arnp_pyro.data.schema import DT, SchemaError

from .neighbours import SLOTS, fixed_role_slots, lane_change_roles, lane_of, side_grid

__all__ = [
    "TaskConfig",
    "Batch",
    "ScenarioTensors",
    "TaskSet",
    "Normalizer",
    "FEATURE_NAMES",
    "N_FEATURES",
    "PHASES",
    "phase_of",
    "MANOEUVRES",
    "manoeuvre_of",
]

_STATE = ("x", "y", "vx", "vy")
_ROLE_FEATS = ("dx", "dy", "vx", "vy", "present")
FEATURE_NAMES = tuple(
    [f"{r}_{c}" for r in SLOTS for c in _ROLE_FEATS] + [f"ego_{c}" for c in _ROLE_FEATS] + ["time"]
)
N_FEATURES = len(FEATURE_NAMES)
N_GROUPS = len(SLOTS) + 1  # eight slots and the ego, five features each
PHASES = ("before", "crossing", "after", "keep")
#: the manoeuvres over a forecast's horizon, in the order of :attr:`Batch.manoeuvre` (and of the
#: intent probabilities, :data:`arnp_pyro.inference.intent.OUTCOMES`)
MANOEUVRES = ("left", "keep", "right")


def manoeuvre_of(kind: str, t0: float, horizon_s: float) -> str:
    """The manoeuvre over a forecast's horizon: the change's side where the horizon holds its
    crossing (:func:`phase_of` ``crossing``), ``keep`` otherwise."""
    return kind if phase_of(kind, t0, horizon_s) == "crossing" else "keep"


def phase_of(kind: str, t0: float, horizon_s: float) -> str:
    """Manoeuvre phase of a forecast: ``crossing`` when its horizon contains the crossing
    (t0 in [-horizon, 0) of a change), ``before`` / ``after`` it, or ``keep``."""
    if kind == "keep":
        return "keep"
    if t0 < -horizon_s - 1e-9:
        return "before"
    return "crossing" if t0 < -1e-9 else "after"


#: the task builder's protocols: ``causal`` (the deployable forecast: a side grid of the
#: surrounding vehicles from frames up to t0), ``causal-ego`` (causal on the ego alone: every other
#: vehicle removed, how much the neighbours help) and ``paper`` (the paper's conditional setting)
PROTOCOLS = ("causal", "paper", "causal-ego")


@dataclass
class TaskConfig:
    """How scenarios become tasks; constructor keywords equal the saved config's keys."""

    history_s: float = 3.0
    horizon_s: float = 4.0
    window: int = 10  # L, frames in each input window (at the downsampled rate)
    stride: int = 1  # downsampling: 1 = 10 Hz, 2 = 5 Hz
    protocol: str = "causal"  # one of PROTOCOLS
    ego_features: str = "auto"  # "auto", "yes", "no"
    max_range: float = 150.0  # m, neighbours farther away along the road are not seen
    eval_t0_step_s: float = 0.5
    eval_t0_min_s: float | None = None  # None: the earliest t0 of any task (first_t0_index)
    eval_t0_max_s: float | None = None
    # True: positions and longitudinal velocities of every input in a frame moving along the road
    # at the ego's longitudinal speed at t0 (a Galilean change of frame), so that no input
    # changes when every vehicle drives faster by the same amount (a faster site). A batch's
    # yc / yt stay road-frame offsets: the Normalizer moves them into the frame (what the model
    # learns) and predict() moves the forecasts back (Batch.frame_v)
    moving_frame: bool = False
    # "absent": a scenario whose source did not observe the vehicles around the ego (an
    # ego-only set) has every slot empty, as a road with nobody on it; "unknown": its slots'
    # presence flags are -1, so that "not observed" is told apart from "nobody there" (sets
    # pooled across sources that do and do not observe neighbours). Where a scenario's
    # neighbours were observed ("neighbours_observed" column, default True) nothing changes
    unobserved_neighbours: str = "absent"

    def __post_init__(self):
        if self.unobserved_neighbours not in ("absent", "unknown"):
            raise ValueError(
                "unobserved_neighbours must be 'absent' or 'unknown', got "
                f"{self.unobserved_neighbours!r}"
            )
        if self.protocol not in PROTOCOLS:
            raise ValueError(
                f"protocol must be one of {', '.join(PROTOCOLS)}, got {self.protocol!r}"
            )
        if self.ego_features not in ("auto", "yes", "no"):
            raise ValueError(f"ego_features must be auto/yes/no, got {self.ego_features!r}")
        if self.window < 1 or self.stride < 1:
            raise ValueError(f"window and stride must be >= 1 (got {self.window}, {self.stride})")
        if self.history_s < 0 or self.horizon_s <= 0:
            raise ValueError("history_s must be >= 0 and horizon_s > 0")
        if self.max_range <= 0:
            raise ValueError(f"max_range must be > 0, got {self.max_range}")

    @property
    def dt(self) -> float:
        return DT * self.stride

    @property
    def n_context(self) -> int:
        return int(round(self.history_s / self.dt)) + 1

    @property
    def n_target(self) -> int:
        return int(round(self.horizon_s / self.dt))


@dataclass
class Batch:
    """A padded, masked batch of tasks (shapes per the package convention)."""

    xc: torch.Tensor  # [B, Nc, L, F]
    yc: torch.Tensor  # [B, Nc, d]
    xt: torch.Tensor  # [B, Nt, L, F]
    yt: torch.Tensor | None  # [B, Nt, d]
    mask_c: torch.Tensor  # [B, Nc] bool
    mask_t: torch.Tensor  # [B, Nt] bool
    t0: torch.Tensor  # [B] seconds
    lead: torch.Tensor  # [B, Nt] seconds after t0 of each target
    scenario: list = field(default_factory=list)
    ego_state_t0: torch.Tensor | None = None  # [B, 4] x, y, vx, vy (m, m/s) in the road frame
    ego_hist: torch.Tensor | None = None  # [B, Nc, 4] raw ego x, y, vx, vy at context frames
    # [B, d] (lateral, longitudinal) velocity of the frame the model works in (m/s): None is
    # the road frame; TaskConfig.moving_frame gives (0, the ego's longitudinal speed at t0).
    # yc / yt stay offsets in the road frame; the Normalizer subtracts the frame's motion and
    # predict() adds it back (Batch.frame_offsets)
    frame_v: torch.Tensor | None = None
    # True where xt / yt begin with the context points themselves (the GP benchmark: every point
    # is a target, context first); the posterior q(z | s_T) then reads the targets alone, not
    # the context twice. Trajectory tasks' targets are the future, apart from the context.
    targets_hold_context: bool = False
    # [B] long, a target like yt (None without targets): the manoeuvre over the horizon,
    # index into MANOEUVRES (left, keep, right): the change's side where the horizon holds its
    # crossing (the ``crossing`` phase), keep otherwise. Never an input
    manoeuvre: torch.Tensor | None = None

    def __post_init__(self):
        ranks = {"xc": 4, "yc": 3, "xt": 4, "yt": 3, "mask_c": 2, "mask_t": 2, "t0": 1, "lead": 2}
        for name, rank in ranks.items():
            v = getattr(self, name)
            if v is None and name == "yt":
                continue
            if not isinstance(v, torch.Tensor):
                raise ValueError(f"batch.{name} must be a tensor, got {type(v).__name__}")
            if v.dim() != rank:
                raise ValueError(
                    f"batch.{name} has shape {tuple(v.shape)}; expected {rank} dimensions "
                    "(shapes: xc/xt [B, N, L, F], yc/yt [B, N, d], masks [B, N], t0 [B], "
                    "lead [B, Nt])"
                )
        for name in ("mask_c", "mask_t"):
            if getattr(self, name).dtype != torch.bool:
                raise ValueError(
                    f"batch.{name} must be a bool tensor, got {getattr(self, name).dtype}"
                )
        for name in ("xc", "yc", "xt", "yt", "t0", "lead"):
            v = getattr(self, name)
            if v is not None and not v.is_floating_point():
                raise ValueError(f"batch.{name} must be a floating-point tensor, got {v.dtype}")
        B, Nc, L, F = self.xc.shape
        if self.xt.shape[0] != B or self.xt.shape[2:] != (L, F):
            raise ValueError(f"xt {tuple(self.xt.shape)} does not match xc {tuple(self.xc.shape)}")
        if self.yc.shape[:2] != (B, Nc):
            raise ValueError(f"yc {tuple(self.yc.shape)} does not match xc {tuple(self.xc.shape)}")
        if self.yt is not None and self.yt.shape[:2] != self.xt.shape[:2]:
            raise ValueError(f"yt {tuple(self.yt.shape)} does not match xt {tuple(self.xt.shape)}")
        if self.yt is not None and self.yt.shape[-1] != self.yc.shape[-1]:
            raise ValueError(f"yt {tuple(self.yt.shape)} and yc {tuple(self.yc.shape)} differ in d")
        if self.mask_c.shape != (B, Nc) or self.mask_t.shape != self.xt.shape[:2]:
            raise ValueError(
                f"batch.mask_c / batch.mask_t shapes {tuple(self.mask_c.shape)} / "
                f"{tuple(self.mask_t.shape)} do not match "
                f"the points [B, Nc] = {(B, Nc)} / [B, Nt] = {tuple(self.xt.shape[:2])}"
            )
        if self.t0.shape != (B,) or self.lead.shape != self.xt.shape[:2]:
            raise ValueError(
                f"t0 {tuple(self.t0.shape)} / lead {tuple(self.lead.shape)} do not match "
                f"[B] = {(B,)} / [B, Nt] = {tuple(self.xt.shape[:2])}"
            )

    @property
    def device(self) -> torch.device:
        return self.xc.device

    def to(self, device) -> Batch:
        def mv(v):
            return v.to(device) if isinstance(v, torch.Tensor) else v

        return Batch(**{k: mv(v) for k, v in self.__dict__.items()})

    def without_targets(self) -> Batch:
        return replace(self, yt=None, manoeuvre=None)

    def select(self, idx) -> Batch:
        idx = torch.as_tensor(idx, dtype=torch.long)

        def sel(v):
            if isinstance(v, torch.Tensor):
                return v[idx.to(v.device)]
            if isinstance(v, list) and v:
                return [v[i] for i in idx.tolist()]
            return v

        return Batch(**{k: sel(v) for k, v in self.__dict__.items()})

    def frame_offsets(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Where the model's frame is at each context and target point relative to the road
        frame, ([B, Nc, d], [B, Nt, d]) metres, or None in the road frame. Context points are
        the frames up to t0 at the targets' spacing (``lead[:, 0]``)."""
        if self.frame_v is None:
            return None
        Nc = self.yc.shape[1]
        dt = self.lead[:, :1]  # [B, 1] s
        tau_c = (torch.arange(Nc, device=dt.device, dtype=dt.dtype) - (Nc - 1)) * dt  # [B, Nc]
        v = self.frame_v[:, None, :]  # [B, 1, d]
        return tau_c[..., None] * v, self.lead[..., None] * v

    def check_finite(self) -> None:
        for name in ("xc", "yc", "xt", "yt", "t0", "lead"):
            v = getattr(self, name)
            # a finite sum has no NaN or infinity in it (one pass, no mask): the entries are
            # looked at one by one only where the sum is not (a NaN, an infinity, an overflow)
            if v is None or torch.isfinite(v.sum()):
                continue
            if not torch.isfinite(v).all():
                bad = (~torch.isfinite(v)).nonzero()[0].tolist()
                raise ValueError(f"batch.{name} holds a non-finite value at index {bad}")


class ScenarioTensors:
    """A scenario set as dense tensors on each scenario's frame grid (padded at the end).

    ``ego [M, T, 4]`` (x, y, vx, vy), ``valid [M, T]``, ``t [M, T]``; the neighbours that ever
    fill a slot as ``agents [G + 1, T, 4]`` with ``agent_present [G + 1, T]`` (row ``G`` is
    "nobody", never present); ``causal_slots [M, T, 8]`` the side grid of each frame and
    ``paper_slots [M, T, 8]`` the lane-change roles as chosen at each frame (row ``k0`` is what
    a forecast at frame ``k0`` follows).

    Built ``part`` scenarios at a time: the tracks' columns are copied for one part only, and
    :meth:`from_parts` takes the parts of a set that is never whole in memory
    (:class:`~arnp_pyro.data.scenario_set.ScenarioFolder`); either way the same tensors.
    """

    def __init__(self, sset: ScenarioSet, stride: int = 1, max_range: float = 150.0,
                 part: int = 512):  # fmt: skip
        self._build([sset], stride, max_range, part)

    @classmethod
    def from_parts(cls, parts, stride: int = 1, max_range: float = 150.0) -> ScenarioTensors:
        """The tensors of the scenario sets ``parts`` (an iterable, read one at a time) end to
        end, as if they were one set."""
        self = cls.__new__(cls)
        self._build(parts, stride, max_range, None)
        return self

    @property
    def nbytes(self) -> int:
        """Bytes of the tensors (what a task set holds of its data)."""
        return sum(v.numel() * v.element_size() for v in (
            self.ego_t, self.valid_t, self.t_t, self.agents_t, self.present_t, self.causal_t,
            self.paper_t))  # fmt: skip

    def _build(self, parts, stride: int, max_range: float, part: int | None) -> None:
        self.ids, self.kind, per, observed = [], [], [], []
        self.has_neighbours = self.fixed_roles = False
        self.stride = stride
        for sset in parts:
            self.ids += list(sset.scenarios["scenario_id"])
            self.kind += list(sset.scenarios["kind"])
            sc = sset.scenarios
            seen = sc["neighbours_observed"] if "neighbours_observed" in sc.columns else None
            observed += [True] * len(sc) if seen is None else [bool(v) for v in seen]
            self.has_neighbours |= sset.has_neighbours
            self.fixed_roles |= sset.fixed_roles
            per += _per_scenario(sset, stride, max_range, part)
        self._assemble(per)
        self.observed_t = torch.tensor(observed, dtype=torch.bool)  # [M] neighbours observed

    def _assemble(self, per: list[dict]) -> None:
        M = len(per)
        T = max(p["T"] for p in per)
        self.length = np.array([p["T"] for p in per], np.int64)
        self.ego = np.zeros((M, T, 4), np.float32)
        self.t = np.full((M, T), np.nan)
        self.frame = np.full((M, T), -1, np.int64)  # the source's frame numbers
        G = sum(p["agents"].shape[1] for p in per)
        agents = np.zeros((G + 1, T, 4), np.float32)
        present = np.zeros((G + 1, T), bool)
        causal = np.full((M, T, len(SLOTS)), G, np.int64)
        paper = np.full((M, T, len(SLOTS)), G, np.int64)
        g = 0
        for i, p in enumerate(per):
            n, a = p["T"], p["agents"].shape[1]
            self.ego[i, :n] = p["ego"]
            self.t[i, :n] = p["t"]
            self.frame[i, :n] = p["frame"]
            agents[g : g + a, :n] = p["agents"].transpose(1, 0, 2)
            present[g : g + a, :n] = p["present"].T
            causal[i, :n] = np.where(p["causal"] >= 0, p["causal"] + g, G)
            paper[i, :n] = np.where(p["paper"] >= 0, p["paper"] + g, G)
            g += a
        self.valid = np.arange(T)[None, :] < self.length[:, None]  # [M, T]
        self.n_agents = G
        self.ego_t = torch.from_numpy(self.ego)
        self.valid_t = torch.from_numpy(self.valid)
        self.t_t = torch.from_numpy(np.nan_to_num(self.t, nan=0.0)).float()
        self.agents_t = torch.from_numpy(agents)
        self.present_t = torch.from_numpy(present)
        self.causal_t = torch.from_numpy(causal)
        self.paper_t = torch.from_numpy(paper)

    @staticmethod
    def _scenario(idx, cols, fixed, row, stride, max_range) -> dict:
        ego_rows = idx[cols["is_ego"][idx]]
        t_ego = cols["t"][ego_rows]
        on_grid = np.round(t_ego / DT).astype(np.int64) % stride == 0
        ego_rows = ego_rows[on_grid]
        grid = cols["frame"][ego_rows]  # [T] sorted (tracks are sorted by frame)
        T = len(grid)
        geometry = int(row["n_lanes"]) > 0

        def lanes(r):
            ln = cols["lane_id"][r]
            if geometry:
                ln = np.where(ln >= 1, ln, lane_of(cols["x"][r], row["lane_x0"], row["lane_width"]))
            return ln

        other = idx[~cols["is_ego"][idx]]
        j = np.searchsorted(grid, cols["frame"][other]).clip(0, max(T - 1, 0))
        on = grid[j] == cols["frame"][other]
        other, j = other[on], j[on]
        aid, col = np.unique(cols["agent_id"][other], return_inverse=True)
        A = len(aid)
        state = np.zeros((T, A, 4))
        pres = np.zeros((T, A), bool)
        y = np.zeros((T, A))
        ln = np.full((T, A), -1, np.int64)
        length = np.zeros((T, A))
        for c, name in enumerate(_STATE):
            state[j, col, c] = cols[name][other]
        pres[j, col] = True
        y[j, col] = cols["y"][other]
        ln[j, col] = lanes(other)
        length[j, col] = cols["length"][other]
        ego_y = cols["y"][ego_rows]
        ego_len = cols["length"][ego_rows].astype(np.float64)
        if A == 0:
            causal = paper = np.full((T, len(SLOTS)), -1, np.int64)
        else:
            causal = side_grid(ego_y, ego_len, lanes(ego_rows), y, length, ln, pres, max_range)
            if fixed is not None:
                roles = [""] * A
                for r, c in zip(other, col, strict=True):
                    roles[c] = fixed[r] or roles[c]
                paper = np.broadcast_to(fixed_role_slots(roles, row["kind"]), causal.shape)
            elif row["kind"] != "keep" and row["origin_lane"] >= 1 and row["target_lane"] >= 1:
                paper = lane_change_roles(
                    ego_y,
                    ego_len,
                    int(row["origin_lane"]),
                    int(row["target_lane"]),
                    y,
                    length,
                    ln,
                    pres,
                    max_range,
                )
            else:
                paper = np.full((T, len(SLOTS)), -1, np.int64)
        # keep only the agents that ever fill a slot
        used = np.unique(np.concatenate([causal.ravel(), np.asarray(paper).ravel()]))
        used = used[used >= 0]
        remap = np.full(A + 1, -1, np.int64)
        remap[used] = np.arange(len(used))
        ego = np.stack([cols[c][ego_rows] for c in _STATE], -1).astype(np.float32)
        return {
            "T": T,
            "t": t_ego[on_grid],
            "frame": grid,
            "ego": ego,
            "agents": state[:, used].astype(np.float32),
            "present": pres[:, used],
            "causal": remap[causal],
            "paper": remap[np.asarray(paper)],
        }


def _per_scenario(sset: ScenarioSet, stride: int, max_range: float, part: int | None) -> list:
    """:meth:`ScenarioTensors._scenario` of each scenario of ``sset``, in its scenarios table's
    order; the tracks' columns copied ``part`` scenarios at a time (all at once for None)."""
    sc, tr = sset.scenarios, sset.tracks
    rows = tr.groupby("scenario_id", sort=False).indices
    fixed_roles = sset.fixed_roles
    part = part or max(len(sc), 1)
    out = []
    for lo in range(0, len(sc), part):
        ids = sc["scenario_id"].iloc[lo : lo + part]
        idx = [rows[s] for s in ids]
        r = np.concatenate(idx)
        cols = {c: tr[c].to_numpy()[r] for c in ("agent_id", "is_ego", "frame", "t", "length")}
        cols.update({c: tr[c].to_numpy(np.float64)[r] for c in _STATE})
        cols["lane_id"] = tr["lane_id"].to_numpy()[r]
        fixed = tr["fixed_role"].to_numpy()[r] if fixed_roles else None
        ends = np.cumsum([0] + [len(i) for i in idx])
        for j in range(len(idx)):
            out.append(ScenarioTensors._scenario(np.arange(ends[j], ends[j + 1]), cols, fixed,
                                                 sc.iloc[lo + j], stride, max_range))  # fmt: skip
    return out


class TaskSet:
    """Tasks (scenario, t0) of a scenario set, and the batches they make."""

    def __init__(self, sset: ScenarioSet | ScenarioFolder | str | os.PathLike,
                 config: TaskConfig | None = None, part: int = 512):  # fmt: skip
        """``sset``: a scenario set in memory, or a saved one (a folder, or a
        :class:`~arnp_pyro.data.scenario_set.ScenarioFolder`) read ``part`` scenarios at a time, so
        that the tracks table of a large set is never whole in memory. The task set keeps the
        tensors and the scenarios table (``scenarios``), not the tracks."""
        self.config = c = config or TaskConfig()
        if isinstance(sset, (str, os.PathLike)):
            sset = ScenarioFolder(sset)
        where = sset.source or "data"
        if c.protocol == "paper":
            if not sset.has_neighbours:
                raise SchemaError(
                    f"{where}: the 'paper' protocol conditions on the surrounding vehicles, and "
                    "this data set has none; use protocol='causal'"
                )
            if not (sset.scenarios["kind"] != "keep").any():
                raise SchemaError(
                    f"{where}: the 'paper' protocol conditions on the target lane of a lane "
                    "change, and this data set holds lane keeping only; use protocol='causal'"
                )
        elif c.protocol != "causal-ego" and sset.fixed_roles:
            raise SchemaError(
                f"{where}: the neighbours of this data set were chosen by the data set from the "
                "lane the ego will enter (LC_NGSIM roles), so a causal side grid cannot be built "
                "from it; use protocol='paper'"
            )
        sc = sset.scenarios
        if c.protocol == "paper":  # the lane changes alone
            sc = sc[sc["kind"] != "keep"].reset_index(drop=True)
        ids = sc["scenario_id"] if c.protocol == "paper" else None
        if isinstance(sset, ScenarioFolder):
            parts = sset.parts(part, ids)
            if c.protocol == "causal-ego":
                parts = (p.ego_only() for p in parts)
            self.tensors = ScenarioTensors.from_parts(parts, c.stride, c.max_range)
        else:
            if ids is not None:
                sset = sset.subset(ids)
            elif c.protocol == "causal-ego":
                sset = sset.ego_only()
            self.tensors = ScenarioTensors(sset, c.stride, c.max_range, part)
        self.scenarios = sc
        self.source = sset.source
        if c.ego_features == "auto":
            self.use_ego = c.protocol != "paper" or not self.tensors.has_neighbours
        else:
            self.use_ego = c.ego_features == "yes"
        Nt = c.n_target
        first = self.first_t0_index()
        lengths = self.tensors.length
        # training t0: full history, every context window and full horizon inside the scenario
        self.train_pairs = [
            (mi, k0) for mi, n in enumerate(lengths) for k0 in range(first, int(n) - Nt)
        ]
        if not self.train_pairs:
            longest = (float(max(lengths)) - 1) * c.dt if len(lengths) else 0.0
            raise SchemaError(
                f"{where}: no scenario is long enough for {c.history_s} s of "
                f"history and {c.horizon_s} s of horizon (the longest ego track is "
                f"{longest:.1f} s)"
            )
        # evaluation grid: t0 every eval_t0_step_s, as training's start, at least one target
        step = max(1, int(round(c.eval_t0_step_s / c.dt)))
        grid = []
        for mi, n in enumerate(lengths):
            tt = self.tensors.t[mi]
            for k0 in range(first, int(n) - 1):
                t0 = tt[k0]
                if c.eval_t0_min_s is not None and t0 < c.eval_t0_min_s - 1e-9:
                    continue
                if c.eval_t0_max_s is not None and t0 > c.eval_t0_max_s + 1e-9:
                    continue
                if int(round(t0 / c.dt)) % step == 0:
                    grid.append((mi, k0))
        self.eval_pairs = grid

    def first_t0_index(self) -> int:
        """The earliest t0 (frame index on a scenario's grid) of any task: its history's
        ``n_context`` points and each point's window of ``window`` frames all inside the
        scenario. An earlier t0 would pad the first windows with absent frames, and how many
        tells how far the scenario's cut, and so its annotated crossing, lies (the padding
        counterfactual test in tests/test_leaks.py)."""
        return self.config.n_context - 1 + self.config.window - 1

    def __len__(self) -> int:
        return len(self.tensors.ids)

    def kinds(self, pairs) -> list[str]:
        return [self.tensors.kind[m] for m, _ in pairs]

    def phases(self, pairs) -> list[str]:
        """Manoeuvre phase of each forecast (:func:`phase_of`)."""
        h = self.config.horizon_s
        return [phase_of(self.tensors.kind[m], float(self.tensors.t[m, k]), h) for m, k in pairs]

    def pair_at(self, scenario_id: str, frame: int) -> tuple[int, int]:
        """The (scenario index, t0 index) of a forecast at a source frame number."""
        m = self.tensors.ids.index(scenario_id)
        k = np.flatnonzero(self.tensors.frame[m] == frame)
        if len(k) == 0:
            raise KeyError(f"scenario {scenario_id!r} has no frame {frame} on its grid")
        return m, int(k[0])

    def sample_pairs(self, batch_size: int, generator: torch.Generator) -> list[tuple[int, int]]:
        idx = torch.randint(len(self.train_pairs), (batch_size,), generator=generator)
        return [self.train_pairs[i] for i in idx.tolist()]

    def slot_agents(self, m: torch.Tensor, k0: torch.Tensor, win: torch.Tensor) -> torch.Tensor:
        """Global agent row [B, N, L, 8] filling each slot at each window frame.

        ``causal``: the side grid of that frame (frames after t0 are masked by :meth:`batch`).
        ``paper``: the vehicles chosen at t0, the same at every frame of every window.
        """
        st = self.tensors
        if self.config.protocol != "paper":
            return st.causal_t[m[:, None, None], win]
        chosen = st.paper_t[m, k0]  # [B, 8]
        return chosen[:, None, None, :].expand(*win.shape, chosen.shape[-1])

    def batch(self, pairs, with_targets: bool = True, last_frame_only: bool = False) -> Batch:
        """Build the batch of the given (scenario index, t0 frame index) pairs.

        ``last_frame_only``: windows of one frame, each point's own (``xc[:, :, -1]`` and
        ``xt[:, :, -1]`` of the full batch, the rest the same), for models that read nothing
        else of the windows (the closed-form regressors)."""
        c = self.config
        st = self.tensors
        m = torch.tensor([p[0] for p in pairs], dtype=torch.long)  # [B]
        k0 = torch.tensor([p[1] for p in pairs], dtype=torch.long)  # [B]
        Nc, Nt, L = c.n_context, c.n_target, 1 if last_frame_only else c.window
        T = st.ego_t.shape[1]
        pts = torch.cat(
            [k0[:, None] - Nc + 1 + torch.arange(Nc), k0[:, None] + 1 + torch.arange(Nt)], dim=1
        )  # [B, Nc+Nt]
        win = pts[:, :, None] - (L - 1) + torch.arange(L)  # [B, N, L]
        inside = (win >= 0) & (win < T)
        winc = win.clamp(0, T - 1)
        valid = inside & st.valid_t[m[:, None, None], winc]  # [B, N, L]
        after = win > k0[:, None, None]  # [B, N, L] frames after t0
        ag = self.slot_agents(m, k0, winc)  # [B, N, L, 8]
        P = st.present_t[ag, winc[..., None]] & valid[..., None]  # [B, N, L, 8]
        if c.protocol != "paper":
            P = P & ~after[..., None]
        Pe = valid & ~after  # the ego is never seen after t0
        if not self.use_ego:
            Pe = torch.zeros_like(Pe)
        ego0 = st.ego_t[m, k0]  # [B, 4]
        tau = (win - k0[:, None, None]).float() * c.dt  # [B, N, L] s from t0
        # the inputs written in place: x [B, N, L, F] = (9 groups of dx, dy, vx, vy, present:
        # the eight slots and the ego) and the time; no intermediate copies of the whole batch
        x = torch.empty(*win.shape, N_FEATURES)  # [B, N, L, F]
        grp = x[..., : N_GROUPS * 5].unflatten(-1, (N_GROUPS, 5))  # [B, N, L, 9, 5], a view
        grp[..., :-1, :4] = st.agents_t[ag, winc[..., None]]  # the slots' states
        grp[..., -1, :4] = st.ego_t[m[:, None, None], winc]  # the ego's
        grp[..., :-1, 4] = P
        grp[..., -1, 4] = Pe
        grp[..., 0] -= ego0[:, None, None, None, 0]  # positions relative to the ego at t0
        grp[..., 1] -= ego0[:, None, None, None, 1]
        if c.moving_frame:  # the frame moving at the ego's longitudinal speed at t0
            v0 = ego0[:, None, None, None, 3]  # [B, 1, 1, 1]
            grp[..., 1] -= v0 * tau[..., None]
            grp[..., 3] -= v0
        grp[..., :4] *= grp[..., 4:]  # an absent vehicle's states are zeros
        if c.unobserved_neighbours == "unknown":  # not observed, rather than nobody there
            blind = ~st.observed_t[m]  # [B]
            grp[blind, ..., :-1, 4] = -1.0
        x[..., -1] = tau / c.horizon_s
        pc = pts.clamp(0, T - 1)
        ego_pts = st.ego_t[m[:, None].expand_as(pc), pc]  # [B, N, 4]
        y = ego_pts[..., :2] - ego0[:, None, :2]  # [B, N, 2]
        pvalid = (pts >= 0) & (pts < T) & st.valid_t[m[:, None].expand_as(pc), pc]
        y = y * pvalid[..., None]
        lead = (pts[:, Nc:] - k0[:, None]).float() * c.dt
        t0 = st.t_t[m, k0]  # [B]
        return Batch(
            xc=x[:, :Nc],
            yc=y[:, :Nc],
            xt=x[:, Nc:],
            yt=y[:, Nc:] if with_targets else None,
            mask_c=pvalid[:, :Nc],
            mask_t=pvalid[:, Nc:],
            t0=t0,
            lead=lead,
            scenario=[st.ids[i] for i in m.tolist()],
            manoeuvre=self._manoeuvres(m, t0) if with_targets else None,
            ego_state_t0=ego0,
            ego_hist=ego_pts[:, :Nc],
            frame_v=torch.stack([torch.zeros_like(ego0[:, 3]), ego0[:, 3]], -1)
            if c.moving_frame
            else None,
        )

    def _manoeuvres(self, m: torch.Tensor, t0: torch.Tensor) -> torch.Tensor:
        """[B] the index into :data:`MANOEUVRES` of each task's manoeuvre over its horizon."""
        h = self.config.horizon_s
        got = [manoeuvre_of(self.tensors.kind[i], float(t), h)
               for i, t in zip(m.tolist(), t0.tolist(), strict=True)]  # fmt: skip
        return torch.tensor([MANOEUVRES.index(k) for k in got], dtype=torch.long)

    def eval_batches(self, batch_size: int = 256):
        for i in range(0, len(self.eval_pairs), batch_size):
            yield self.batch(self.eval_pairs[i : i + batch_size])


@dataclass
class Normalizer:
    """Per-feature shift/scale of the present entries and per-dimension output scale.

    Fitted on training tasks only and saved with every checkpoint. Presence flags and the time
    feature are left as they are; absent entries stay 0. Outputs are scaled without a shift, so
    that y = 0 at t0 is kept.
    """

    x_mean: list = field(default_factory=lambda: [0.0] * N_FEATURES)
    x_std: list = field(default_factory=lambda: [1.0] * N_FEATURES)
    y_scale: list = field(default_factory=lambda: [1.0, 1.0])

    @classmethod
    def fit(
        cls, tasks: TaskSet, max_tasks: int = 4000, seed: int = 0, chunk: int = 256
    ) -> Normalizer:
        """Mean and s.d. of each feature over its present entries, and the RMS of each output
        dimension, on up to ``max_tasks`` tasks (the evaluation grid, else the training
        pairs), accumulated ``chunk`` tasks at a time in float64: the memory of one batch of
        ``chunk``, whatever the data's size."""
        pairs = tasks.eval_pairs or tasks.train_pairs
        rng = np.random.default_rng(seed)
        if len(pairs) > max_tasks:
            pairs = [pairs[i] for i in rng.choice(len(pairs), max_tasks, replace=False)]
        n = torch.zeros(N_GROUPS, dtype=torch.float64)  # present entries per group
        s1 = torch.zeros(N_GROUPS, 4, dtype=torch.float64)  # their sums
        s2 = torch.zeros(N_GROUPS, 4, dtype=torch.float64)  # and sums of squares
        y2, ny = torch.zeros(2, dtype=torch.float64), 0
        for i in range(0, len(pairs), chunk):
            b = tasks.batch(pairs[i : i + chunk])
            x = torch.cat([b.xc.flatten(0, 2), b.xt.flatten(0, 2)]).double()  # [n, F]
            g = x[:, : N_GROUPS * 5].reshape(-1, N_GROUPS, 5)  # [n, groups, 4 states + flag]
            w = (g[..., 4] > 0.5).double()  # [n, groups]
            n += w.sum(0)
            s1 += (g[..., :4] * w[..., None]).sum(0)
            s2 += (g[..., :4] ** 2 * w[..., None]).sum(0)
            yc, yt = _in_frame(b)
            y = torch.cat([yt[b.mask_t], yc[b.mask_c]]).double()
            y2 += y.pow(2).sum(0)
            ny += len(y)
        mean = [0.0] * N_FEATURES
        std = [1.0] * N_FEATURES
        for r in range(N_GROUPS):
            if n[r] < 2:
                continue
            m = s1[r] / n[r]
            var = ((s2[r] - n[r] * m**2) / (n[r] - 1)).clamp_min(0.0)  # unbiased, as torch.std
            for c in range(4):
                mean[r * 5 + c] = float(m[c])
                std[r * 5 + c] = max(float(var[c].sqrt()), 1e-3)
        ys = (y2 / max(ny, 1)).sqrt().clamp_min(1e-3)
        return cls(mean, std, ys.tolist())

    def as_dict(self) -> dict:
        return asdict(self)

    def _xt(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != len(self.x_mean):
            raise ValueError(
                f"batch has {x.shape[-1]} features per frame, the normaliser was fitted on "
                f"{len(self.x_mean)}"
            )
        mean = torch.tensor(self.x_mean, dtype=x.dtype, device=x.device)
        std = torch.tensor(self.x_std, dtype=x.dtype, device=x.device)
        out = (x - mean) / std
        if x.shape[-1] != N_FEATURES:  # generic regression tasks: plain standardisation
            return out
        g = N_GROUPS * 5  # five features per group, the presence flag last; then the time
        present = (x[..., 4:g:5] > 0.5).repeat_interleave(5, dim=-1)  # [..., g]
        out = torch.cat([torch.where(present, out[..., :g], 0.0), x[..., g:]], -1)
        out[..., 4:g:5] = x[..., 4:g:5]  # the flags themselves as they are
        return out

    def y_scale_t(self, like: torch.Tensor) -> torch.Tensor:
        return torch.tensor(self.y_scale, dtype=like.dtype, device=like.device)

    def transform(self, b: Batch) -> Batch:
        """Normalised inputs; outputs in the batch's frame (:meth:`Batch.frame_offsets`), scaled."""
        s = self.y_scale_t(b.yc)
        yc, yt = _in_frame(b)
        ego0 = b.ego_state_t0
        if b.frame_v is not None and ego0 is not None:
            ego0 = torch.cat([ego0[:, :2], ego0[:, 2:4] - b.frame_v], -1)  # velocity in the frame
        return replace(
            b,
            xc=self._xt(b.xc),
            xt=self._xt(b.xt),
            yc=yc / s,
            yt=None if yt is None else yt / s,
            ego_state_t0=ego0,
        )


def _in_frame(b: Batch) -> tuple[torch.Tensor, torch.Tensor | None]:
    """yc, yt of a batch in its model frame (the road frame unless ``frame_v`` is set)."""
    off = b.frame_offsets()
    if off is None:
        return b.yc, b.yt
    return b.yc - off[0], None if b.yt is None else b.yt - off[1]
