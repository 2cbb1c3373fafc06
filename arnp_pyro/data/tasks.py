"""Learning tasks of the paper (section III): windows of neighbour states -> ego offsets.

A *task* is one scenario at one forecast time t0. With ``dt`` the frame period (0.1 s, or more
after downsampling):

* context points: the frames t0 - history .. t0 (``Nc = history/dt + 1``), targets: the frames
  t0 + dt .. t0 + horizon (``Nt = horizon/dt``);
* the input of a point at frame t is the window of its last ``L`` frames (x̄_t of the paper), each
  frame holding ``F`` features (see :data:`FEATURE_NAMES`): for each neighbour role its position
  relative to the ego's position *at t0* (a frame fixed at t0, never the ego's position at a
  target time), its velocity and a presence flag; the ego's own states (masked after t0, always);
  and the frame's time relative to t0 divided by the horizon;
* the output y_t is the ego's (lateral, longitudinal) position minus its position at t0.

Protocols: ``paper`` lets target windows use the neighbours' observed future (prediction
conditioned on the surrounding vehicles' trajectories, as in the paper); ``causal`` masks every
frame after t0 (the deployable forecast). Ego features are used in ``causal`` and where the data
has no neighbours (``ego_features='auto'``); in ``paper`` with neighbours the input is the
neighbours alone, as in the paper.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch

from .schema import DT, NEIGHBOUR_ROLES, ROLES, ScenarioSet, SchemaError

__all__ = [
    "TaskConfig",
    "Batch",
    "ScenarioTensors",
    "TaskSet",
    "Normalizer",
    "FEATURE_NAMES",
    "N_FEATURES",
]

_STATE = ("x", "y", "vx", "vy")
FEATURE_NAMES = tuple(
    [f"{r}_{c}" for r in NEIGHBOUR_ROLES for c in ("dx", "dy", "vx", "vy", "present")]
    + [f"ego_{c}" for c in ("dx", "dy", "vx", "vy", "present")]
    + ["time"]
)
N_FEATURES = len(FEATURE_NAMES)
_PRESENT_IDX = [i for i, n in enumerate(FEATURE_NAMES) if n.endswith("_present")]
_VALUE_IDX = [i for i, n in enumerate(FEATURE_NAMES) if not n.endswith("_present") and n != "time"]


@dataclass
class TaskConfig:
    """How scenarios become tasks; constructor keywords equal the saved config's keys."""

    history_s: float = 3.0
    horizon_s: float = 4.0
    window: int = 10  # L, frames in each input window (at the downsampled rate)
    stride: int = 1  # downsampling: 1 = 10 Hz, 2 = 5 Hz
    protocol: str = "paper"  # "paper" or "causal"
    ego_features: str = "auto"  # "auto", "yes", "no"
    eval_t0_step_s: float = 0.5
    eval_t0_min_s: float | None = None  # None: earliest t0 with a full history
    eval_t0_max_s: float | None = None

    def __post_init__(self):
        if self.protocol not in ("paper", "causal"):
            raise ValueError(f"protocol must be 'paper' or 'causal', got {self.protocol!r}")
        if self.ego_features not in ("auto", "yes", "no"):
            raise ValueError(f"ego_features must be auto/yes/no, got {self.ego_features!r}")
        if self.window < 1 or self.stride < 1:
            raise ValueError(f"window and stride must be >= 1 (got {self.window}, {self.stride})")
        if self.history_s < 0 or self.horizon_s <= 0:
            raise ValueError("history_s must be >= 0 and horizon_s > 0")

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

    def __post_init__(self):
        B, Nc, L, F = self.xc.shape
        if self.xt.shape[0] != B or self.xt.shape[2:] != (L, F):
            raise ValueError(f"xt {tuple(self.xt.shape)} does not match xc {tuple(self.xc.shape)}")
        if self.yc.shape[:2] != (B, Nc):
            raise ValueError(f"yc {tuple(self.yc.shape)} does not match xc {tuple(self.xc.shape)}")
        if self.yt is not None and self.yt.shape[:2] != self.xt.shape[:2]:
            raise ValueError(f"yt {tuple(self.yt.shape)} does not match xt {tuple(self.xt.shape)}")
        if self.mask_c.shape != (B, Nc) or self.mask_t.shape != self.xt.shape[:2]:
            raise ValueError("mask shapes do not match the points")

    @property
    def device(self) -> torch.device:
        return self.xc.device

    def to(self, device) -> Batch:
        def mv(v):
            return v.to(device) if isinstance(v, torch.Tensor) else v

        return Batch(**{k: mv(v) for k, v in self.__dict__.items()})

    def without_targets(self) -> Batch:
        return replace(self, yt=None)

    def select(self, idx) -> Batch:
        idx = torch.as_tensor(idx, dtype=torch.long)

        def sel(v):
            if isinstance(v, torch.Tensor):
                return v[idx.to(v.device)]
            if isinstance(v, list) and v:
                return [v[i] for i in idx.tolist()]
            return v

        return Batch(**{k: sel(v) for k, v in self.__dict__.items()})

    def check_finite(self) -> None:
        for name in ("xc", "yc", "xt", "yt"):
            v = getattr(self, name)
            if v is not None and not torch.isfinite(v).all():
                bad = (~torch.isfinite(v)).nonzero()[0].tolist()
                raise ValueError(f"batch.{name} holds a non-finite value at index {bad}")


class ScenarioTensors:
    """A scenario set as dense tensors on a frame grid (padded at the end per scenario)."""

    def __init__(self, sset: ScenarioSet, stride: int = 1):
        f = sset.frames
        ids = list(sset.scenarios["scenario_id"])
        self.ids = ids
        self.direction = list(sset.scenarios["direction"])
        self.has_neighbours = sset.has_neighbours
        pos = {s: i for i, s in enumerate(ids)}
        m = f["scenario_id"].map(pos).to_numpy()
        role = (
            f["role"].cat.codes.to_numpy()
            if hasattr(f["role"], "cat")
            else np.array([ROLES.index(r) for r in f["role"]])
        )
        # per scenario: frame order, keeping frames on the grid through t = 0
        t = f["t"].to_numpy()
        k = np.round(t / DT).astype(np.int64)
        keep = (k % stride) == 0
        m, role, k, t = m[keep], role[keep], k[keep], t[keep]
        vals = f.loc[keep, list(_STATE)].to_numpy(np.float64)
        present = f.loc[keep, "present"].to_numpy(bool)
        kmin = np.full(len(ids), np.iinfo(np.int64).max)
        np.minimum.at(kmin, m, k)
        kmax = np.full(len(ids), np.iinfo(np.int64).min)
        np.maximum.at(kmax, m, k)
        self.length = ((kmax - kmin) // stride + 1).astype(np.int64)  # [M]
        T = int(self.length.max())
        j = (k - kmin[m]) // stride
        self.states = np.zeros((len(ids), T, len(ROLES), 4), np.float32)  # [M, T, R, 4]
        self.present = np.zeros((len(ids), T, len(ROLES)), bool)  # [M, T, R]
        self.t = np.full((len(ids), T), np.nan)  # [M, T]
        self.states[m, j, role] = vals
        self.present[m, j, role] = present
        self.t[m, j] = t
        self.valid = np.arange(T)[None, :] < self.length[:, None]  # [M, T]
        self.stride = stride
        self.states_t = torch.from_numpy(self.states)
        self.present_t = torch.from_numpy(self.present)
        self.valid_t = torch.from_numpy(self.valid)
        self.t_t = torch.from_numpy(np.nan_to_num(self.t, nan=0.0)).float()


class TaskSet:
    """Tasks (scenario, t0) of a scenario set, and the batches they make."""

    def __init__(self, sset: ScenarioSet, config: TaskConfig | None = None):
        self.config = config or TaskConfig()
        self.sset = sset
        self.tensors = ScenarioTensors(sset, self.config.stride)
        c = self.config
        if c.protocol == "paper" and not self.tensors.has_neighbours:
            raise SchemaError(
                f"{sset.source or 'data'}: the 'paper' protocol conditions on the surrounding "
                "vehicles, and this data set has none; use protocol='causal'"
            )
        if c.ego_features == "auto":
            self.use_ego = c.protocol == "causal" or not self.tensors.has_neighbours
        else:
            self.use_ego = c.ego_features == "yes"
        Nc, Nt = c.n_context, c.n_target
        lengths = self.tensors.length
        # training t0: full history and full horizon inside the scenario
        self.train_pairs = [
            (mi, k0) for mi, n in enumerate(lengths) for k0 in range(Nc - 1, int(n) - Nt)
        ]
        if not self.train_pairs:
            raise SchemaError(
                f"{sset.source or 'data'}: no scenario is long enough for {c.history_s} s of "
                f"history and {c.horizon_s} s of horizon"
            )
        # evaluation grid: t0 every eval_t0_step_s, full history, at least one target frame
        step = max(1, int(round(c.eval_t0_step_s / c.dt)))
        grid = []
        for mi, n in enumerate(lengths):
            tt = self.tensors.t[mi]
            for k0 in range(Nc - 1, int(n) - 1):
                t0 = tt[k0]
                if c.eval_t0_min_s is not None and t0 < c.eval_t0_min_s - 1e-9:
                    continue
                if c.eval_t0_max_s is not None and t0 > c.eval_t0_max_s + 1e-9:
                    continue
                if int(round(t0 / c.dt)) % step == 0:
                    grid.append((mi, k0))
        self.eval_pairs = grid

    def __len__(self) -> int:
        return len(self.tensors.ids)

    def sample_pairs(self, batch_size: int, generator: torch.Generator) -> list[tuple[int, int]]:
        idx = torch.randint(len(self.train_pairs), (batch_size,), generator=generator)
        return [self.train_pairs[i] for i in idx.tolist()]

    def batch(self, pairs, with_targets: bool = True) -> Batch:
        """Build the batch of the given (scenario index, t0 frame index) pairs."""
        c = self.config
        st = self.tensors
        m = torch.tensor([p[0] for p in pairs], dtype=torch.long)  # [B]
        k0 = torch.tensor([p[1] for p in pairs], dtype=torch.long)  # [B]
        Nc, Nt, L = c.n_context, c.n_target, c.window
        T = st.states_t.shape[1]
        pts = torch.cat(
            [k0[:, None] - Nc + 1 + torch.arange(Nc), k0[:, None] + 1 + torch.arange(Nt)], dim=1
        )  # [B, Nc+Nt]
        win = pts[:, :, None] - (L - 1) + torch.arange(L)  # [B, N, L]
        inside = (win >= 0) & (win < st.valid_t.shape[1])
        winc = win.clamp(0, T - 1)
        mm = m[:, None, None].expand_as(winc)
        valid = inside & st.valid_t[mm, winc]  # [B, N, L]
        S = st.states_t[mm, winc]  # [B, N, L, R, 4]
        P = st.present_t[mm, winc] & valid[..., None]  # [B, N, L, R]
        ego0 = st.states_t[m, k0, 0]  # [B, 4]
        rel = S.clone()
        rel[..., 0] = S[..., 0] - ego0[:, None, None, None, 0]
        rel[..., 1] = S[..., 1] - ego0[:, None, None, None, 1]
        after = win > k0[:, None, None]  # [B, N, L] frames after t0
        P = P.clone()
        P[..., 0] &= ~after  # the ego is never seen after t0
        if not self.use_ego:
            P[..., 0] = False
        if c.protocol == "causal":
            P[..., 1:] &= ~after[..., None]
        feats = torch.cat([rel, P[..., None].float()], dim=-1) * P[..., None].float()  # [B,N,L,R,5]
        # layout: neighbours first, then the ego, then time
        feats = torch.cat([feats[..., 1:, :], feats[..., :1, :]], dim=-2).flatten(-2)  # [B,N,L,30]
        tk = st.t_t[m]  # [B, T]
        t0 = tk.gather(1, k0[:, None])  # [B, 1]
        tw = (win - k0[:, None, None]).float() * c.dt / c.horizon_s  # [B, N, L]
        x = torch.cat([feats, tw[..., None]], dim=-1)  # [B, N, L, F]
        pc = pts.clamp(0, T - 1)
        ego_pts = st.states_t[m[:, None].expand_as(pc), pc, 0]  # [B, N, 4]
        y = ego_pts[..., :2] - ego0[:, None, :2]  # [B, N, 2]
        pvalid = (pts >= 0) & (pts < st.valid_t.shape[1]) & st.valid_t[m[:, None].expand_as(pc), pc]
        y = y * pvalid[..., None]
        lead = (pts[:, Nc:] - k0[:, None]).float() * c.dt
        return Batch(
            xc=x[:, :Nc],
            yc=y[:, :Nc],
            xt=x[:, Nc:],
            yt=y[:, Nc:] if with_targets else None,
            mask_c=pvalid[:, :Nc],
            mask_t=pvalid[:, Nc:],
            t0=t0[:, 0],
            lead=lead,
            scenario=[st.ids[i] for i in m.tolist()],
            ego_state_t0=ego0,
            ego_hist=ego_pts[:, :Nc],
        )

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
    def fit(cls, tasks: TaskSet, max_tasks: int = 4000, seed: int = 0) -> Normalizer:
        pairs = tasks.eval_pairs or tasks.train_pairs
        rng = np.random.default_rng(seed)
        if len(pairs) > max_tasks:
            pairs = [pairs[i] for i in rng.choice(len(pairs), max_tasks, replace=False)]
        b = tasks.batch(pairs)
        x = torch.cat([b.xc.flatten(0, 2), b.xt.flatten(0, 2)])  # [n, F]
        mean = [0.0] * N_FEATURES
        std = [1.0] * N_FEATURES
        for r in range(len(NEIGHBOUR_ROLES) + 1):
            pres = x[:, r * 5 + 4] > 0.5
            if pres.sum() < 2:
                continue
            for c in range(4):
                v = x[pres, r * 5 + c]
                mean[r * 5 + c] = float(v.mean())
                std[r * 5 + c] = float(v.std().clamp_min(1e-3))
        y = torch.cat([b.yt[b.mask_t], b.yc[b.mask_c]])
        ys = y.pow(2).mean(0).sqrt().clamp_min(1e-3)
        return cls(mean, std, ys.tolist())

    def as_dict(self) -> dict:
        return asdict(self)

    def _xt(self, x: torch.Tensor) -> torch.Tensor:
        mean = torch.tensor(self.x_mean, dtype=x.dtype, device=x.device)
        std = torch.tensor(self.x_std, dtype=x.dtype, device=x.device)
        out = (x - mean) / std
        if x.shape[-1] != N_FEATURES:  # generic regression tasks: plain standardisation
            return out
        pres = torch.zeros_like(x[..., :1]).expand_as(x).clone()
        for r in range(len(NEIGHBOUR_ROLES) + 1):
            pres[..., r * 5 : r * 5 + 4] = x[..., r * 5 + 4 : r * 5 + 5]
        out = torch.where(pres > 0.5, out, torch.zeros_like(out))
        keep = torch.zeros(x.shape[-1], dtype=torch.bool, device=x.device)
        keep[_PRESENT_IDX] = True
        keep[-1] = True
        return torch.where(keep, x, out)

    def y_scale_t(self, like: torch.Tensor) -> torch.Tensor:
        return torch.tensor(self.y_scale, dtype=like.dtype, device=like.device)

    def transform(self, b: Batch) -> Batch:
        s = self.y_scale_t(b.yc)
        return replace(
            b,
            xc=self._xt(b.xc),
            xt=self._xt(b.xt),
            yc=b.yc / s,
            yt=None if b.yt is None else b.yt / s,
        )
