"""Training: stochastic variational inference with ClippedAdam, checkpoints, resumption.

The objective (``FitConfig.objective``) is a member of Pyro's ``Trace_ELBO`` family. The default,
``"ml"``, is the predictive objective: :class:`TracePredictive`, a ``Trace_ELBO`` subclass paired
with the conditional-prior guide q(z | s_C), which trains the decoder with z as a forecast draws
it. ``"trace"`` is eq. 5, the paper's objective (``Trace_ELBO`` with the posterior guide
q(z | s_T)), one flag away (``arnp train --objective trace``). docs/models.md gives the measured
difference.

A step is what ``pyro.infer.SVI.step`` does, written as the torch loop of Pyro's own distributed
examples: the objective's ``differentiable_loss`` of the model/guide pair, ``backward``, and
one step of Pyro's ``ClippedAdam`` over all of the module's parameters (``SVI`` with the
``pyro.optim.ClippedAdam`` wrapper keeps one optimiser per parameter and traces the parameters of
every step). The numbers are the same (``tests/test_training.py`` checks the two trajectories
agree); the time differs by less than this machine's noise: ``SVI.step`` measured between 3 %
faster and 14 % slower over five runs of the ``overhead`` benchmark (``bench/steps.py``).

Loss scaling: the ELBO of a batch is divided by its number of valid target points, so the loss
(and the learning rate) mean the same for any batch size: nats per target point.
"""

from __future__ import annotations

import functools
import json
import math
import signal
import threading
import time
import warnings
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import pyro
import torch
from pyro.infer import Trace_ELBO, TraceMeanField_ELBO
from pyro.optim.clipped_adam import ClippedAdam

from arnp_pyro.data.files import atomic_write_bytes
from arnp_pyro.data.tasks import Normalizer, TaskSet

from .checkpoint import (
    CheckpointError,
    load_checkpoint,
    read_run_config,
    restore_model,
    run_lock,
    save_checkpoint,
    write_run_config,
)
from .predict import log_likelihood

__all__ = [
    "FitConfig",
    "FINETUNE_LR",
    "OBJECTIVES",
    "FitResult",
    "TrainingDiverged",
    "TrainingInterrupted",
    "fit",
    "PerPointELBO",
    "TraceIWAE",
    "fit_residual_scale",
    "fit_config_for",
    "torch_threads",
    "make_elbo",
    "guide_for",
    "TracePredictive",
]


#: the training objectives, each with the guide of the model it pairs with: q(z | s_T) for the
#: ELBOs of eq. 5, the conditional prior q(z | s_C) for the predictive objective
OBJECTIVES = {"ml": "prior_guide", "trace": "guide", "meanfield": "guide", "iwae": "guide"}
OBJECTIVE_HELP = (
    "the training objective, of Pyro's Trace_ELBO family: ml (the default), the predictive "
    "objective, a Trace_ELBO subclass with z from the conditional prior; trace, eq. 5, the "
    "paper's ELBO; meanfield, eq. 5 with an analytic KL; iwae, the importance-weighted bound"
)


#: the learning rate of fine-tuning a trained model on new data (``sim2real``); a fresh training
#: takes ``FitConfig.lr``, the GP benchmark ``GPBenchConfig.lr`` (the reference protocol's)
FINETUNE_LR = 3e-4


def _setting(default, help: str, lo=None, hi=None):
    """A FitConfig field with its help and range in its metadata, declared once: the check
    below and the command line's options (``arnp train``) both read them. Integers lie in
    [lo, hi]; floats in (lo, hi]; ``None`` stays allowed where it is the default."""
    return field(default=default, metadata={"help": help, "range": (lo, hi)})


@dataclass
class FitConfig:
    steps: int = _setting(3000, "SVI steps", 0)
    batch_size: int = _setting(16, "tasks per step", 1)
    lr: float = _setting(1e-3, "learning rate of a fresh training", 0.0, 10.0)
    lr_decay: float = _setting(1.0, "ClippedAdam's per-step learning-rate decay (lrd)", 0.0, 1.0)
    clip_norm: float = _setting(10.0, "gradient clipping norm", 0.0, 1e9)
    # the training objective, a member of Pyro's Trace_ELBO family: "ml" (the default: the
    # predictive objective, TracePredictive, z from the conditional prior), "trace" (eq. 5, the
    # paper's: Trace_ELBO with a Monte Carlo KL), "meanfield" (analytic KL), "iwae" (the
    # importance-weighted bound over num_particles >= 2 samples of z, TraceIWAE). "ml" is the
    # default because it was measured to calibrate ARNP where eq. 5 does not (docs/results.md,
    # "The objective"). OBJECTIVES lists them.
    objective: str = field(default="ml", metadata={"help": OBJECTIVE_HELP, "choices": OBJECTIVES})
    num_particles: int = _setting(8, "samples of z per step (one without a latent path)", 1)
    kl_anneal_steps: int = _setting(0, "steps over which the KL weight rises from 0 to 1", 0)
    val_every: int = _setting(250, "steps between validations", 1)
    val_tasks: int = _setting(256, "validation tasks", 1)
    val_samples: int = _setting(16, "predictive samples of a validation task", 1)
    patience: int | None = _setting(None, "validations without improvement before stopping", 1)
    checkpoint_every: int = _setting(250, "steps between checkpoints", 1)
    log_every: int = _setting(25, "steps between log records", 1)
    seed: int = field(default=0, metadata={"help": "training seed"})
    num_threads: int | None = _setting(None, "torch threads while fitting (None: the caller's)", 1)

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise ValueError(
                f"FitConfig.objective must be one of {sorted(OBJECTIVES)}, got {self.objective!r}"
            )
        check_ranges(self)


def range_text(annotation: str, lo, hi) -> str:
    """The range rule of a settings field, in words: integers [lo, hi], floats (lo, hi]."""
    if str(annotation).startswith("int"):
        return f"an integer >= {lo}" if hi is None else f"an integer in [{lo}, {hi}]"
    return f"in ({lo:g}, {hi:g}]"


def in_declared_range(v, annotation: str, lo, hi) -> bool:
    """Whether ``v`` lies in a field's declared range (the rule of :func:`range_text`)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    if str(annotation).startswith("int"):
        return isinstance(v, int) and v >= lo and (hi is None or v <= hi)
    return lo < v <= hi


def check_range(name: str, v, annotation: str, metadata: dict) -> None:
    """Refuse ``v`` outside ``metadata["range"]``, naming the setting; ``None`` passes where the
    annotation allows it."""
    if v is None and "None" in str(annotation):
        return
    if not in_declared_range(v, annotation, *metadata["range"]):
        raise ValueError(f"{name} must be {range_text(annotation, *metadata['range'])}, got {v!r}")


def check_ranges(settings) -> None:
    """Refuse any field of a settings dataclass outside the range its metadata declares (the
    range the command line's option takes too), naming the class and the field."""
    for f in fields(settings):
        if "range" in f.metadata:
            where = f"{type(settings).__name__}.{f.name}"
            check_range(where, getattr(settings, f.name), f.type, f.metadata)


def _with_old_names(init):
    """``FitConfig(elbo=...)``, the old name of ``objective``, still read, with a
    DeprecationWarning (``dataclasses.replace`` and the saved config see ``objective`` alone)."""

    @functools.wraps(init)
    def __init__(self, *args, elbo: str | None = None, **kwargs):
        if elbo is not None:
            warnings.warn("FitConfig(elbo=...) is deprecated: use FitConfig(objective=...)",
                          DeprecationWarning, stacklevel=2)  # fmt: skip
            if kwargs.setdefault("objective", elbo) != elbo:
                raise ValueError("FitConfig: give objective= alone (elbo= is its old name)")
        init(self, *args, **kwargs)

    return __init__


def _deprecated_elbo(self) -> str:
    """The old name of :attr:`FitConfig.objective` (deprecated)."""
    warnings.warn("FitConfig.elbo is deprecated: read FitConfig.objective", DeprecationWarning,
                  stacklevel=2)  # fmt: skip
    return self.objective


FitConfig.__init__ = _with_old_names(FitConfig.__init__)
FitConfig.elbo = property(_deprecated_elbo)


def fit_config_for(steps: int, seed: int, validations: int = 6, logs_per_validation: int = 1,
                   **kw) -> FitConfig:  # fmt: skip
    """The one factory of a run's FitConfig: validating (and checkpointing) about
    ``validations`` times over ``steps`` (every 10 to 250 steps), on 128 validation tasks with 8
    samples each, logging ``logs_per_validation`` times a validation where the interval divides
    (the jobs log twice); ``kw``: any other FitConfig field."""
    every = max(10, min(250, steps // validations))
    log_every = every // logs_per_validation if every % logs_per_validation == 0 else every
    return FitConfig(
        steps=steps,
        val_every=every,
        log_every=max(1, log_every),
        checkpoint_every=every,
        val_tasks=128,
        val_samples=8,
        seed=seed,
        **kw,
    )


@dataclass
class FitResult:
    step: int
    best_val_nll: float | None
    history: list = field(default_factory=list)
    stopped_early: bool = False
    seconds: float = 0.0
    steps_per_second: float = 0.0


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped by SIGINT or SIGTERM, its checkpoint and log saved first
    (``resume=True`` continues it to the uninterrupted result)."""

    def __init__(self, run_dir, step: int, signum: int):
        super().__init__(f"{signal.Signals(signum).name} at step {step}")
        self.run_dir, self.step, self.signum = run_dir, step, signum


@contextmanager
def _signals_stop_training(active: bool):
    """While active (in the main thread), SIGINT and SIGTERM set a flag that the loop reads
    after each step, so it saves and stops between steps, not in one; the earlier handlers come
    back afterwards. Returns the flag: ``{"signal": None or the signal number}``."""
    flag = {"signal": None}
    if not active or threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum, frame):
        flag["signal"] = signum

    before = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in before.items():
            signal.signal(s, h)


class TrainingDiverged(RuntimeError):
    """The loss became NaN or infinite; the last good checkpoint was kept."""


class PerPointELBO:
    """An ELBO divided by the number of valid target points of the batch (nats per point)."""

    def __init__(self, elbo):
        self.elbo = elbo

    def __call__(self, model, guide, batch, enc=None):
        n = batch.mask_t.sum().clamp_min(1).to(batch.xc.dtype)
        return self.elbo.differentiable_loss(model, guide, batch, enc) / n


class TraceIWAE(Trace_ELBO):
    """The importance-weighted bound (Burda, Grosse & Salakhutdinov 2016) per task:

    ``log 1/K sum_k p(y_T, z_k | s_C) / q(z_k | s_T)``, ``z_k ~ q(z | s_T)``, summed over tasks,

    with the K particles vectorised (dim ``-max_plate_nesting - 1``) and the task plate at
    dim -2, as in every model of the registry. K = 1 is eq. 5 (``Trace_ELBO``); as K grows it
    tends to the predictive log-likelihood itself, so the decoder is no longer trained only with
    the z of a posterior that has seen the targets. Reparameterised latent sites only.
    """

    min_particles = 2

    def differentiable_loss(self, model, guide, *args, **kwargs):
        if self.num_particles < self.min_particles or (
            self.num_particles > 1 and not self.vectorize_particles
        ):
            raise ValueError(
                f"{type(self).__name__} needs num_particles >= {self.min_particles}, vectorised"
            )
        model_tr, guide_tr = self._get_vectorized_trace(model, guide, args, kwargs)
        K = self.num_particles
        lw = 0.0
        for tr, sign in ((model_tr, 1.0), (guide_tr, -1.0)):
            for name, site in tr.nodes.items():
                if site["type"] != "sample" or "log_prob" not in site:
                    continue
                if sign < 0 and not site["fn"].has_rsample:
                    raise ValueError(f"TraceIWAE: guide site {name!r} is not reparameterised")
                lp = site["log_prob"] * site["scale"]
                while lp.dim() < 3:
                    lp = lp.unsqueeze(0)
                lw = lw + sign * lp.sum(-1)  # [K, B]: targets (dim -1) summed per task
        iw = torch.logsumexp(lw.expand(K, *lw.shape[1:]), dim=0) - math.log(K)  # [B]
        return -iw.sum()


class TracePredictive(TraceIWAE):
    """The predictive log-likelihood, the forecast's own score, as the training objective:

    ``log 1/K sum_k p(y_T | z_k, s_C)``, ``z_k ~ q(z | s_C)`` (the conditional prior),

    which is :class:`TraceIWAE` with the conditional prior as the guide (``prior_guide`` of the
    model, :func:`guide_for`): the prior and the proposal cancel in every weight. It is the
    "ML" objective of Foong et al. (NeurIPS 2020) and the one the bootstrapped NPs of Lee et al.
    (NeurIPS 2020) train with. Unlike eq. 5, the decoder is trained with z as a forecast draws it,
    from a latent path that has not seen the targets. K = 1 is allowed (a single-sample,
    biased-low estimate); a model without a latent path gets its plain log-likelihood.
    """

    min_particles = 1


def guide_for(model, cfg: FitConfig):
    """The guide the objective ``cfg.objective`` pairs with ``model.model``: q(z | s_T) (eq.
    3-5) for the ELBOs, the conditional prior q(z | s_C) for ``"ml"``."""
    return getattr(model, OBJECTIVES[cfg.objective])


def make_elbo(cfg: FitConfig, latent: bool = True):
    """The estimator of ``cfg.objective`` (Trace_ELBO, TraceMeanField_ELBO, TraceIWAE or
    TracePredictive); pair it with :func:`guide_for`'s guide. ``latent=False`` (a model without
    a latent path, whose particles would all be the same): one particle."""
    k = cfg.num_particles if latent else 1
    if cfg.objective in ("iwae", "ml"):
        if cfg.objective == "iwae" and not latent:  # no z to weight: the bound is the likelihood
            return TracePredictive(num_particles=1, max_plate_nesting=2)
        cls = TraceIWAE if cfg.objective == "iwae" else TracePredictive
        return cls(num_particles=k, vectorize_particles=k > 1, max_plate_nesting=2)
    cls = {"trace": Trace_ELBO, "meanfield": TraceMeanField_ELBO}[cfg.objective]
    return cls(num_particles=k, vectorize_particles=k > 1, max_plate_nesting=2)


def _device(model):
    p = next(iter(model.parameters()), None)
    return p.device if p is not None else torch.device("cpu")


def validation_nll(model, val: TaskSet, n_tasks: int, samples: int, seed: int = 0) -> float:
    """Mean per-point predictive NLL (nats, metres) on a fixed subset of validation tasks."""
    pairs = val.eval_pairs[:: max(1, len(val.eval_pairs) // n_tasks)][:n_tasks]
    with torch.random.fork_rng(devices=[]):  # leave the training RNG stream untouched
        torch.manual_seed(seed)
        tot, cnt = 0.0, 0
        for i in range(0, len(pairs), 128):
            b = val.batch(pairs[i : i + 128])
            ll = log_likelihood(model, b, samples)
            tot += float(-ll.sum())
            cnt += int(b.mask_t.sum())
    model.train()
    return tot / max(cnt, 1)


@torch.no_grad()
def fit_residual_scale(model, tasks: TaskSet, n_tasks: int = 512) -> None:
    """The residual rule: per-horizon, per-axis RMS of the prediction errors on ``tasks``."""
    from .predict import predict

    model.residual_scale = None
    pairs = tasks.eval_pairs[:: max(1, len(tasks.eval_pairs) // n_tasks)][:n_tasks]
    sq, cnt = 0.0, 0.0
    for i in range(0, len(pairs), 128):
        b = tasks.batch(pairs[i : i + 128])
        p = predict(model, b, num_samples=16, seed=0)
        s = model.normalizer.y_scale_t(p.loc)
        err = (p.mean - b.yt.to(p.loc.device)) / s  # normalised units [B, Nt, d]
        m = p.mask[..., None].to(err.dtype)
        sq = sq + (err**2 * m).sum(0)
        cnt = cnt + m.sum(0)
    model.residual_scale = (sq / cnt.clamp_min(1)).sqrt().clamp_min(1e-3).cpu()  # [Nt, d]


def _finite_or_diverge(compute, args, what: str, step: int, model, run_dir) -> float:
    """Run ``compute``; a NaN/inf result, or distribution validation refusing NaN parameters,
    stops training with :class:`TrainingDiverged` (the last good checkpoint is left alone)."""
    try:
        value = compute(*args)
    except ValueError as e:
        if "Expected parameter" not in str(e):
            raise
        value = float("nan")
    if not math.isfinite(value):
        kept = run_dir / "checkpoint.pt" if run_dir else "(none: no run_dir)"
        raise TrainingDiverged(
            f"{model.name}: {what} {value} at step {step}; the last good checkpoint {kept} is kept"
        )
    return value


def run_record(model, tasks: TaskSet, cfg: FitConfig, **extra) -> dict:
    """The ``config.json`` of a run: model and its config, task and fit settings, and extras."""
    return {
        "model": model.name,
        "model_config": model.config_dict(),
        "task_config": asdict(tasks.config),
        "fit_config": asdict(cfg),
        **extra,
    }


def _open_run_log(run_dir: Path, start: int):
    """``log.jsonl`` for appending, holding only the records of steps up to ``start``.

    A run killed after logging steps past its last checkpoint repeats those steps on resume, so
    their records are dropped first (the file is rewritten atomically); a fresh start (``start``
    0) begins an empty log. Temporary files of writes cut off by a kill are removed.
    """
    for stale in run_dir.glob(".*.tmp"):
        stale.unlink(missing_ok=True)
    path = run_dir / "log.jsonl"
    kept = []
    if start > 0 and path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # a line cut off by a kill
                continue
            if isinstance(rec, dict) and rec.get("step", math.inf) <= start:
                kept.append(line)
    atomic_write_bytes(path, "".join(f"{line}\n" for line in kept).encode())
    return open(path, "a")


@dataclass
class _Loop:
    """What the training loop carries between steps, and what a checkpoint saves of it."""

    model: object
    cfg: FitConfig
    run_dir: Path | None
    optim: object
    gen: torch.Generator
    step: int = 0
    best: float = math.inf
    bad_evals: int = 0
    history: list = field(default_factory=list)
    run_loss: float = 0.0  # the loss summed since the last log record

    @property
    def guide(self):
        """The guide that ``cfg.objective`` pairs with the model (:func:`guide_for`)."""
        return guide_for(self.model, self.cfg)

    def save(self, step: int, name: str = "checkpoint.pt") -> None:
        """An atomic checkpoint of the model, optimiser, RNG streams and loop state."""
        if self.run_dir is None:
            return
        ps = {k: v.detach().cpu() for k, v in pyro.get_param_store().items()}
        save_checkpoint(
            self.run_dir / name,
            self.model,
            {
                "step": step,
                "best_val_nll": None if math.isinf(self.best) else self.best,
                "bad_evals": self.bad_evals,
                "history": self.history,
                "run_loss": self.run_loss,
                "fit_config": asdict(self.cfg),
                "optim_state": self.optim.state_dict(),
                "param_store": ps,
                "rng": {"torch": torch.get_rng_state(), "batches": self.gen.get_state()},
            },
        )

    def restore(self, device) -> None:
        """Continue from ``run_dir/checkpoint.pt``: weights, optimiser, RNG streams, history."""
        if self.run_dir is None:
            raise ValueError("resume=True needs run_dir")
        model = self.model
        state = load_checkpoint(self.run_dir / "checkpoint.pt", expect_model=model.name)
        restore_model(model, state)
        model.to(device)
        pyro.clear_param_store()
        pyro.module(model.name, model)  # register the restored weights
        for k, v in state["param_store"].items():
            if k in pyro.get_param_store():
                pyro.get_param_store()[k].data.copy_(v.to(device))
        opt = state["optim_state"]
        if not (isinstance(opt, dict) and {"state", "param_groups"} <= set(opt)):
            raise CheckpointError(
                f"{self.run_dir / 'checkpoint.pt'}: its optimiser state was written by the "
                "per-parameter Pyro optimiser of an earlier arnp-pyro; training cannot resume "
                "from it (its weights still load): start the run again without resume"
            )
        self.optim.load_state_dict(opt)
        self.gen.set_state(state["rng"]["batches"])
        torch.set_rng_state(state["rng"]["torch"])
        self.step = state["step"]
        self.best = state["best_val_nll"] if state["best_val_nll"] else math.inf
        self.bad_evals, self.history = state["bad_evals"], state["history"]
        self.run_loss = float(state.get("run_loss", 0.0))

    def validate(self, val: TaskSet, done: int) -> float:
        """Validation NLL; a new best is saved as ``best.pt``."""
        cfg = self.cfg
        v = _finite_or_diverge(
            validation_nll,
            (self.model, val, cfg.val_tasks, cfg.val_samples),
            "validation NLL",
            done,
            self.model,
            self.run_dir,
        )
        if v < self.best - 1e-4:
            self.best, self.bad_evals = v, 0
            self.save(done, "best.pt")
        else:
            self.bad_evals += 1
        return v


def _mark_completed(run_dir: Path | None, step: int) -> None:
    """The run folder says it is whole only once fit returns."""
    if run_dir is not None:
        saved = read_run_config(run_dir)
        write_run_config(run_dir, {**saved, "completed": True, "final_step": step})


def _fit_closed_form(model, train, val, cfg: FitConfig, run_dir, t_start: float) -> FitResult:
    """Closed-form models: fit, the residual rule where it applies, save."""
    model.fit_closed_form(train, model.normalizer)
    if model.residual_predictive:
        fit_residual_scale(model, val if val is not None else train)
    best = validation_nll(model, val, cfg.val_tasks, cfg.val_samples) if val else None
    if run_dir is not None:
        extra = {"step": 0, "best_val_nll": best, "history": [], "fit_config": asdict(cfg)}
        save_checkpoint(run_dir / "checkpoint.pt", model, extra)
        save_checkpoint(run_dir / "best.pt", model, extra)
    _mark_completed(run_dir, 0)
    return FitResult(0, best, [], False, time.time() - t_start, 0.0)


def _svi_step(loss_fn, loop: _Loop, train: TaskSet, device, step: int) -> float:
    """One SVI step on a fresh batch (the objective per target point), with KL annealing; a
    non-finite loss stops training before the optimiser moves."""
    model, cfg = loop.model, loop.cfg
    pairs = train.sample_pairs(cfg.batch_size, loop.gen)
    batch = model.normalizer.transform(train.batch(pairs)).to(device)
    model.kl_beta = min(1.0, (step + 1) / cfg.kl_anneal_steps) if cfg.kl_anneal_steps else 1.0

    def step_once():
        loop.optim.zero_grad(set_to_none=True)
        enc = model.encode(batch)  # Φ once per step, shared by model and guide
        loss = loss_fn(model.model, loop.guide, batch, enc)  # -ELBO per target point
        value = float(loss.detach())
        if math.isfinite(value):
            loss.backward()
            loop.optim.step()
        return value

    return _finite_or_diverge(step_once, (), "loss", step + 1, model, loop.run_dir)


def _finish(loop: _Loop, train: TaskSet, val: TaskSet | None, end: int) -> None:
    """``best.pt`` for a run without validation; the residual rule on the best weights."""
    model, run_dir = loop.model, loop.run_dir
    if val is None and run_dir is not None and not (run_dir / "best.pt").exists():
        loop.save(end, "best.pt")
    if model.residual_predictive:
        if run_dir is not None and (run_dir / "best.pt").exists() and val is not None:
            restore_model(model, load_checkpoint(run_dir / "best.pt"))
        fit_residual_scale(model, val if val is not None else train)
        loop.save(end, "best.pt")


@contextmanager
def torch_threads(n: int | None):
    """Run the block with ``n`` torch intra-op threads (None or 0: as they are), then give the
    caller back its own number: a library call must not change the process's thread count."""
    before = torch.get_num_threads()
    if n:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def fit(
    model,
    train: TaskSet,
    val: TaskSet | None = None,
    config: FitConfig | None = None,
    run_dir=None,
    resume: bool = False,
    progress: bool = True,
    run_info: dict | None = None,
) -> FitResult:
    """Train ``model`` on ``train`` by SVI on ``cfg.objective`` (a loss of the Trace_ELBO family;
    the predictive objective by default), checkpointing into ``run_dir``.

    The Pyro param store is cleared first (module parameters are registered by ``pyro.module``).
    ``resume=True`` continues from ``run_dir/checkpoint.pt``: the interrupted and resumed run
    gives the same result as an uninterrupted one. The loop: a step (:func:`_svi_step`), a log
    record every ``log_every`` steps with a validation every ``val_every`` (:meth:`_Loop.validate`),
    a checkpoint every ``checkpoint_every`` (:meth:`_Loop.save`), early stopping on patience.
    """
    cfg = config or FitConfig()
    lock = run_lock(run_dir) if run_dir is not None else nullcontext()
    with torch_threads(cfg.num_threads), lock:
        return _fit(model, train, val, cfg, run_dir, resume, progress, run_info)


def _fit(model, train, val, cfg: FitConfig, run_dir, resume, progress, run_info) -> FitResult:
    from tqdm.auto import tqdm

    run_dir = Path(run_dir) if run_dir is not None else None
    pyro.clear_param_store()
    pyro.set_rng_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    if model.normalizer is None:
        model.normalizer = Normalizer.fit(train, seed=cfg.seed)
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
        write_run_config(run_dir, run_record(model, train, cfg, **(run_info or {})))
    t_start = time.time()
    if not model.trainable:
        return _fit_closed_form(model, train, val, cfg, run_dir, t_start)
    model.fit_mean_function(train, model.normalizer)  # a fitted mean function's closed form

    optim = ClippedAdam(model.parameters(), lr=cfg.lr, lrd=cfg.lr_decay, clip_norm=cfg.clip_norm)
    loss_fn = PerPointELBO(make_elbo(cfg, model.has_latent))
    device = _device(model)
    loop = _Loop(model, cfg, run_dir, optim, gen)
    if resume:
        loop.restore(device)
    start = loop.step
    log_f = _open_run_log(run_dir, start) if run_dir is not None else None
    model.train()
    bar = tqdm(range(start, cfg.steps), initial=start, total=cfg.steps, disable=not progress,
               desc=f"fit {model.name}", unit="step")  # fmt: skip
    t_loop = time.time()
    # the optimiser holds the module's parameters: no param store
    with model.unregistered(), _signals_stop_training(run_dir is not None) as interrupt:
        stopped, step = _loop_steps(
            loop, bar, loss_fn, train, val, device, log_f, t_start, interrupt
        )
    end = step + 1 if cfg.steps > start else start
    elapsed = time.time() - t_loop  # the steps alone (not the residual rule of _finish)
    _finish(loop, train, val, end)
    _mark_completed(run_dir, end)
    best = None if math.isinf(loop.best) else loop.best
    return FitResult(end, best, loop.history, stopped, time.time() - t_start,
                     (end - start) / max(elapsed, 1e-9))  # fmt: skip


def _loop_steps(loop: _Loop, bar, loss_fn, train, val, device, log_f, t_start, interrupt):
    """The steps of :func:`fit`; returns (stopped early, last step). A signal seen after a
    step saves the checkpoint and raises :class:`TrainingInterrupted`."""
    model, cfg = loop.model, loop.cfg
    stopped, step = False, loop.step
    try:
        for step in bar:
            loop.run_loss += _svi_step(loss_fn, loop, train, device, step)
            done = step + 1
            if done % cfg.log_every == 0:
                rec = {
                    "step": done,
                    "loss": loop.run_loss / cfg.log_every,
                    "kl_beta": model.kl_beta,
                    "seconds": round(time.time() - t_start, 2),
                }
                loop.run_loss = 0.0
                bar.set_postfix(elbo_per_point=f"{-rec['loss']:.3f}")
                if val is not None and done % cfg.val_every == 0:
                    rec["val_nll"] = loop.validate(val, done)
                loop.history.append(rec)
                if log_f:
                    log_f.write(json.dumps(rec) + "\n")
                    log_f.flush()
            if done % cfg.checkpoint_every == 0 or done == cfg.steps:
                loop.save(done)
            if cfg.patience is not None and loop.bad_evals >= cfg.patience:
                stopped = True
                loop.save(done)
                break
            if interrupt["signal"] is not None:
                loop.save(done)
                raise TrainingInterrupted(loop.run_dir, done, interrupt["signal"])
    finally:
        bar.close()
        if log_f:
            log_f.close()
    return stopped, step
