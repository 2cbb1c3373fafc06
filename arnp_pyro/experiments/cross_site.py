"""Across sites: every model trained on one site and tested on another.

A *site* is a data set given as ``sim:REGIME`` (the simulator in that regime, ``i80`` or
``us101``, generated once with a fixed seed and cached) or as a path any reader takes
(:func:`arnp_pyro.data.load_any`); ``NAME=SPEC`` names it. For every ordered pair of sites
(A, B), each model is trained on A's training split (validated on A's) and evaluated on B's test
split; the pair (B, B) is the in-site reference that a transfer is measured against.

All sites get the same task: ``causal`` when every site has neighbours, else ``causal-ego`` (the
ego alone everywhere, so that no model sees inputs at test that it never had in training), and
one history length for all (the shortest any site needs, see
:func:`arnp_pyro.experiments.common.with_task_seconds`). Each site's ego speeds are reported
beside the table: a site faster than any training site is the first suspect when a transfer
fails (inputs and outputs that scale with speed, a normaliser fitted on the slower site).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from arnp_pyro.data import ScenarioSet
from arnp_pyro.data.schema import SchemaError
from arnp_pyro.inference.evaluate import collect, scores
from arnp_pyro.inference.svi import FitConfig
from arnp_pyro.tables import markdown_table, num

from .common import (
    LEARNED_AND_FLOORS,
    MAX_SCENARIOS,
    MAX_STEPS,
    JobSettings,
    fit_fields,
    job_fit_config,
    jsonable,
    load_data,
    per_process,
    read_tuned,
    run_parallel,
    score_summary,
    task_sets,
    train_or_reuse,
    with_task_seconds,
    worker_threads,
    write_json,
)

__all__ = [
    "CrossSiteConfig",
    "parse_site",
    "check_site",
    "load_site",
    "cross_site",
    "write_cross_site_report",
]

SIM_REGIMES = ("i80", "us101")


@dataclass
class CrossSiteConfig(JobSettings):
    """Settings of ``arnp cross-site``: the shared ones (:class:`JobSettings`) and its own."""

    sites: tuple = field(
        default=("sim:i80", "sim:us101"),
        metadata={"help": "sites: sim:i80, sim:us101 or a data path, each optionally NAME=SPEC"},
    )
    models: tuple = field(default=LEARNED_AND_FLOORS, metadata={"help": "registry names"})
    steps: int = field(
        default=1200, metadata={"help": "SVI steps of each model", "range": (1, MAX_STEPS)}
    )
    lr: float = field(
        default=FitConfig.lr, metadata={"help": "learning rate", "range": (0.0, math.inf)}
    )
    n_scenarios: int = field(
        default=300,
        metadata={"help": "scenarios of each simulated site", "range": (3, MAX_SCENARIOS)},
    )
    protocol: str | None = field(
        default=None,
        metadata={
            "help": "causal or causal-ego; default: causal-ego when a site has no neighbours"
        },
    )
    # input frames to compare: "road" (positions and velocities on the road) and/or "moving"
    # (TaskConfig.moving_frame: a frame moving at the ego's speed at t0, speed-invariant inputs)
    frames: tuple = field(
        default=("road",),
        metadata={"help": "input frames to compare: road, moving (speed-invariant inputs)"},
    )

    workers: int = field(
        default=1, metadata={"help": "processes training side by side", "range": (1, 1024)}
    )

    def __post_init__(self):
        super().__post_init__()
        if len(self.sites) < 2:
            raise ValueError(f"sites: at least two are needed, got {list(self.sites)}")
        names = [parse_site(s)[0] for s in self.sites]
        if len(set(names)) != len(names):
            raise ValueError(f"sites: names must differ, got {names} (name them NAME=SPEC)")
        bad = set(self.frames) - {"road", "moving"}
        if bad or not self.frames:
            raise ValueError(f"frames: expected 'road' and/or 'moving', got {list(self.frames)}")


def parse_site(spec: str) -> tuple[str, str]:
    """``NAME=SPEC`` or ``SPEC`` -> (name, spec); a bare spec is named after its regime or file."""
    name, eq, rest = spec.partition("=")
    if eq:
        if not name or not rest:
            raise ValueError(f"site {spec!r}: expected NAME=SPEC")
        return name, rest
    if spec.startswith("sim:"):
        return f"sim-{spec[4:]}", spec
    return Path(spec.rstrip("/")).stem, spec


def check_site(spec: str) -> None:
    """Refuse a site that cannot be loaded, before any work is done."""
    if spec.startswith("sim:"):
        if spec[4:] not in SIM_REGIMES:
            raise ValueError(f"site {spec!r}: simulator regime must be one of {SIM_REGIMES}")
    elif not Path(spec).exists():
        raise SchemaError(f"site {spec!r}: no such file or folder")


def load_site(spec: str, cache: Path, n_scenarios: int, seed: int) -> ScenarioSet:
    """The scenarios of one site, split into train/val/test (simulated sets cached)."""
    check_site(spec)
    if spec.startswith("sim:"):
        return load_data(None, n_scenarios, seed, cache, regime=spec[4:])
    return load_data(spec, n_scenarios, seed)


def _speeds(sset: ScenarioSet) -> dict:
    """Ego speed (m/s) quantiles over every ego frame of the site."""
    ego = sset.tracks[sset.tracks["is_ego"]]
    v = np.hypot(ego["vx"].to_numpy(float), ego["vy"].to_numpy(float))
    q = np.quantile(v, [0.05, 0.5, 0.95]) if len(v) else [math.nan] * 3
    return {"p05": float(q[0]), "p50": float(q[1]), "p95": float(q[2])}


def _protocol(cfg: CrossSiteConfig, sets: dict) -> str:
    if cfg.protocol:
        return cfg.protocol
    return "causal" if all(s.has_neighbours for s in sets.values()) else "causal-ego"


def _load_sites(cfg: CrossSiteConfig, out: Path) -> dict:
    """Each site's scenario set (simulated ones cached in ``out/data``)."""
    return {
        n: load_site(s, out / "data", cfg.n_scenarios, cfg.seed)
        for n, s in map(parse_site, cfg.sites)
    }


def site_job(fr: str, a: str, m: str, cfg: CrossSiteConfig, out: Path, protocol: str,
             history: float, threads: int, sets: dict | None = None) -> dict:  # fmt: skip
    """Model ``m`` trained on site ``a`` in input frame ``fr`` (or reused), scored on the test
    split of every site: ``{"a->b": scores}``. In this process or a worker (``sets`` read
    again when not given)."""
    torch.set_num_threads(threads)

    def make():  # every site's task sets in frame fr, once per process
        task, over = replace(cfg, history_s=history), {"moving_frame": fr == "moving"}
        data = sets if sets is not None else _load_sites(cfg, out)
        return {n: task_sets(s, task, protocol, task_over=over) for n, s in data.items()}

    key = ("cross-site", str(out), cfg.sites, cfg.n_scenarios, cfg.seed, protocol, history, fr,
           cfg.horizon_s, cfg.eval_t0_step_s)  # fmt: skip
    tasks = per_process(key, make)
    tr, va, _ = tasks[a]
    t = read_tuned(cfg.tuned).get(m, {})
    fcfg = job_fit_config(cfg.steps, cfg.batch_size, cfg.lr, cfg.seed)
    model, _ = train_or_reuse(
        m,
        out / "runs" / f"{protocol}-h{history:g}-{fr}" / a / m,
        tr,
        va,
        replace(fcfg, **fit_fields(t.get("fit", {}), cfg.steps)),
        seed=cfg.seed,
        device=cfg.device,
        model_overrides=t.get("model"),
    )
    return {
        f"{a}->{b}": score_summary(jsonable(scores(collect(model, tasks[b][2], cfg.num_samples,
                                                           cfg.seed))))
        for b in tasks
    }  # fmt: skip


def cross_site(cfg: CrossSiteConfig | None = None, out_dir="cross_site_out", progress=True):
    """Train on each site, test on every site (the trainings in ``cfg.workers`` processes);
    returns the dict written to ``cross_site.json``."""
    cfg = cfg or CrossSiteConfig()
    for spec in cfg.sites:
        check_site(parse_site(spec)[1])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.time()
    sets = _load_sites(cfg, out)
    protocol = _protocol(cfg, sets)
    history = cfg.history_s or min(
        with_task_seconds(JobSettings(), s).history_s for s in sets.values()
    )
    results: dict = {fr: {m: {} for m in cfg.models} for fr in cfg.frames}
    jobs = [(fr, a, m) for fr in cfg.frames for a in sets for m in cfg.models]
    threads = cfg.threads or worker_threads(cfg.workers)  # the same for any worker count
    extra = () if cfg.workers > 1 else (sets,)
    args = [(fr, a, m, cfg, out, protocol, history, threads, *extra) for fr, a, m in jobs]
    for (fr, _, m), r in zip(jobs, run_parallel(site_job, args, cfg.workers, "cross-site",
                                                progress), strict=True):  # fmt: skip
        results[fr][m].update(r)
    doc = {
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "config": jsonable({**asdict(cfg), "history_s": history}),
        "protocol": protocol,
        "torch_threads": threads,  # per training job
        "workers": cfg.workers,
        "sites": {
            n: {
                "spec": dict(map(parse_site, cfg.sites))[n],
                "scenarios": s.scenarios["split"].value_counts().to_dict(),
                "kinds": s.kind_counts(),
                "test_kinds": s.split("test").kind_counts(),
                "ego_speed": _speeds(s),
                "has_neighbours": bool(s.has_neighbours),
            }
            for n, s in sets.items()
        },
        "results": results,
    }
    doc["seconds"] = round(time.time() - t_all, 1)
    write_json(out / "cross_site.json", doc)
    write_cross_site_report(doc, out / "cross_site.md")
    return doc


def _table(res: dict, pairs: list, cell) -> list[str]:
    rows = [[m, *(cell(r.get(p) or {}) for p in pairs)] for m, r in res.items()]
    return markdown_table(["model", *pairs], rows)


def write_cross_site_report(doc: dict, path) -> None:
    sites = list(doc["sites"])
    pairs = [f"{a}->{b}" for b in sites for a in sites]  # grouped by the test site
    c = doc["config"]
    lines = [
        "# arnp-pyro: across sites",
        "",
        f"Protocol `{doc['protocol']}`, {c['history_s']:g} s history, {c['horizon_s']:g} s "
        f"horizon, {c['steps']} training steps, seed {c['seed']}; {doc['seconds']} s. "
        "A->B: trained on site A, tested on site B (B->B is the in-site reference). Frames: "
        "`road` (inputs as measured on the road), `moving` (inputs and outputs in a frame moving "
        "at the ego's speed at t0, so that a uniformly faster site gives the same inputs).",
        "",
    ]
    rows = [
        [
            n,
            f"`{s['spec']}`",
            s["scenarios"],
            s["test_kinds"],
            " / ".join(f"{s['ego_speed'][q]:.1f}" for q in ("p05", "p50", "p95")),
        ]
        for n, s in doc["sites"].items()
    ]
    header = ("site", "source", "scenarios", "test kinds", "ego speed p05 / p50 / p95 (m/s)")
    lines += markdown_table(header, rows)
    for fr, res in doc["results"].items():
        for group, title in (("all", "all forecasts"), ("crossing", "forecasts over the crossing")):
            for h in ("3", "4"):
                lines += ["", f"## Frame `{fr}`: lateral RMSE (m) at {h} s, {title}", ""]
                lines += _table(
                    res,
                    pairs,
                    lambda r, g=group, h=h: num((r.get(g) or {}).get("lateral_rmse", {}).get(h), 2),
                )
        lines += [
            "",
            f"## Frame `{fr}`: NLL (nats per point) / 90 % coverage at 3 s, all forecasts",
            "",
        ]
        lines += _table(
            res,
            pairs,
            lambda r: (
                f"{num((r.get('all') or {}).get('nll'), 2)} / "
                f"{num((r.get('all') or {}).get('coverage_90_3s'), 2)}"
            ),
        )
    Path(path).write_text("\n".join(lines) + "\n")
