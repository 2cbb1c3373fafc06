"""Shared part of the closed-form regressors (RKHS, BLR): from features of a task at t0 to the
ego offsets at every target frame, a Gaussian per frame and axis.

A subclass gives ``features(batch) -> [B, p]`` (float64), ``_fit(X, Y, held_out, generator,
n_held)`` (``n_held``: the held-out scenarios' count) returning its state (a dict of tensors)
and ``_predict_state(Xs, state) -> (mean, var)`` ``[b, o]`` with ``o = Nt * d``. The
regression target is the deviation from the constant-velocity extrapolation of the context
(``mean_function='cv'``) or the offsets themselves (``'zero'``).
"""

from __future__ import annotations

import pyro
import torch

from .base import ForecastModel

__all__ = ["FeatureRegressor"]


class FeatureRegressor(ForecastModel):
    trainable = False

    def __init__(self, config):
        super().__init__(config)
        self.register_buffer("_anchor", torch.zeros(1))  # carries the device
        self.state = None  # dict of tensors once fitted

    # -- to be given by a subclass ------------------------------------------------------------
    def features(self, batch) -> torch.Tensor:  # pragma: no cover - abstract
        """[B, p] from each point's own frame alone (``x[:, :, -1]``): the fit builds its
        batches with windows of that one frame."""
        raise NotImplementedError

    def _fit(self, X, Y, held_out, generator, n_held: int = 0) -> dict:  # pragma: no cover
        raise NotImplementedError

    def _predict_state(self, Xs, state) -> tuple:  # pragma: no cover - abstract
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------------
    def _mean(self, batch):
        if self.config.mean_function == "cv":
            return self.context_velocity_extrapolation(batch)
        return batch.lead[..., None].expand(*batch.lead.shape, batch.yc.shape[-1]) * 0.0

    def fit_closed_form(self, tasks, normalizer) -> None:
        """Features and targets of (at most ``max_train_tasks``) training tasks; 20 % of the
        training scenarios held out for the subclass's choice of hyper-parameters."""
        c = self.config
        g = torch.Generator().manual_seed(c.seed)
        pairs = tasks.train_pairs
        if len(pairs) > c.max_train_tasks:
            pairs = [pairs[i] for i in torch.randperm(len(pairs), generator=g)[: c.max_train_tasks]]
        feats, ys, scen = [], [], []
        for i in range(0, len(pairs), 512):
            # the features read each point's own frame alone: windows of one frame suffice
            b = normalizer.transform(tasks.batch(pairs[i : i + 512], last_frame_only=True))
            feats.append(self.features(b))
            ys.append((b.yt - self._mean(b)).flatten(1).double())
            scen += [p[0] for p in pairs[i : i + 512]]
        X, Y = torch.cat(feats), torch.cat(ys)
        scen = torch.tensor(scen)
        ids = scen.unique()
        held = ids[torch.randperm(len(ids), generator=g)[: max(1, len(ids) // 5)]]
        ho = torch.isin(scen, held)
        n_held = len(held)
        if ho.all():  # a single training scenario: choose on the training tasks themselves
            ho, n_held = torch.zeros_like(ho), 0
        self.state = self._fit(X, Y, ho, g, n_held)
        self.state["n_out"] = torch.tensor(Y.shape[1])

    def closed_form_state(self):
        return self.state

    def load_closed_form_state(self, state):
        self.state = dict(state)

    def predict_loc_scale(self, batch):
        """The fitted Gaussian of every target point, loc and scale [B, Nt, d] (normalised
        units, the mean function added); unfitted, the prior: zero mean, unit scale."""
        B, Nt = batch.mask_t.shape
        d = batch.yc.shape[-1]
        if self.state is None:
            loc = batch.yc.new_zeros(B, Nt, d)
            return loc, torch.ones_like(loc)
        st = {k: v.to(batch.yc.device) for k, v in self.state.items()}
        n_fit = int(st["n_out"]) // d  # target frames it was fitted for
        mean, var = self._predict_state(self.features(batch), st)
        loc = mean.to(batch.yc.dtype).view(B, n_fit, d)
        scale = var.sqrt().to(batch.yc.dtype).view(B, n_fit, d)
        if Nt > n_fit:  # padded targets past the fitted horizon: repeat the last frame
            loc = torch.cat([loc, loc[:, -1:].expand(B, Nt - n_fit, d)], 1)
            scale = torch.cat([scale, scale[:, -1:].expand(B, Nt - n_fit, d)], 1)
        loc, scale = loc[:, :Nt], scale[:, :Nt]
        if self.config.mean_function == "cv":
            loc = loc + self.context_velocity_extrapolation(batch)
        return loc, scale

    def model(self, batch, enc=None):
        self.register()
        self.check_batch(batch)
        loc, scale = self.predict_loc_scale(batch)
        with pyro.plate("tasks", loc.shape[0], dim=-2):
            self.emit(batch, loc, scale)
