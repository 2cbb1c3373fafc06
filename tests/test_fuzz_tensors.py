"""Malformed tensors and settings given to the library directly: a ValueError that names what is
wrong, or a prediction whose numbers are finite; never a traceback from inside torch or Pyro."""

import traceback
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from arnp_pyro.data import TaskSet
from arnp_pyro.data.tasks import Batch, Normalizer
from arnp_pyro.inference import FitConfig, log_likelihood, predict
from arnp_pyro.models import build

ROOT = str(Path(__file__).resolve().parents[1])
SMALL = {"rnn_hidden": 8, "hidden": [16, 16], "decoder_hidden": [16], "latent_dim": 4, "n_heads": 2}
FIELDS = ("xc", "yc", "xt", "yt", "mask_c", "mask_t", "t0", "lead")
MUTATIONS = ("drop_dim", "add_dim", "shorter_points", "float_mask", "int_values", "nan", "inf",
             "empty_context", "fewer_features", "python_list")  # fmt: skip


@pytest.fixture(scope="module")
def model_and_batch(small_sim):
    tasks = TaskSet(small_sim.with_split(seed=0).split("train"))
    m = build("arnp", SMALL, seed=0)
    m.normalizer = Normalizer.fit(tasks, seed=0)
    return m, tasks.batch(tasks.eval_pairs[:3])


def _mutate(b: Batch, field: str, how: str) -> dict:
    d = dict(b.__dict__)
    v = d[field]
    if how == "drop_dim":
        d[field] = v[..., 0] if v.dim() > 1 else v[0]
    elif how == "add_dim":
        d[field] = v[..., None]
    elif how == "shorter_points" and v.dim() >= 2:
        d[field] = v[:, :-1]
    elif how == "float_mask" and v.dtype == torch.bool:
        d[field] = v.float()
    elif how == "int_values":
        d[field] = v.long()
    elif how in ("nan", "inf") and v.is_floating_point():
        v = v.clone()
        v.view(-1)[v.numel() // 2] = float("nan") if how == "nan" else float("inf")
        d[field] = v
    elif how == "empty_context":
        d["mask_c"] = torch.zeros_like(b.mask_c)
    elif how == "fewer_features" and field in ("xc", "xt"):
        d["xc"], d["xt"] = b.xc[..., :-1], b.xt[..., :-1]
    elif how == "python_list":
        d[field] = v.tolist()
    return d


def _ours(e: BaseException) -> bool:
    last = traceback.extract_tb(e.__traceback__)[-1].filename
    return ROOT in last and "site-packages" not in last


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(field=st.sampled_from(FIELDS), how=st.sampled_from(MUTATIONS))
def test_malformed_batches_are_refused_clearly_or_predicted_finitely(model_and_batch, field, how):
    m, b = model_and_batch
    try:
        bad = Batch(**_mutate(b, field, how))
        p = predict(m, bad, 2, seed=0)
        ll = log_likelihood(m, bad, prediction=p)
    except ValueError as e:
        assert _ours(e), f"{field}/{how}: raised inside a library: {e!r}"
        assert any(f in str(e) for f in (*FIELDS, "features", "dims", "non-finite")), str(e)
        return
    assert torch.isfinite(p.samples).all() and torch.isfinite(ll).all(), (field, how)


@pytest.mark.parametrize(
    "kw,needle",
    [
        ({"steps": -5}, "steps"),
        ({"batch_size": 0}, "batch_size"),
        ({"lr": 0.0}, "lr"),
        ({"lr": float("nan")}, "lr"),
        ({"num_particles": 0}, "num_particles"),
        ({"val_every": 2.5}, "val_every"),
        ({"patience": 0}, "patience"),
    ],
)
def test_fit_settings_out_of_range_are_refused(kw, needle):
    with pytest.raises(ValueError, match=f"FitConfig.{needle}"):
        FitConfig(**kw)


def test_predict_refuses_bad_sample_counts(model_and_batch):
    m, b = model_and_batch
    for n in (0, -1, 2.5):
        with pytest.raises(ValueError, match="num_samples"):
            predict(m, b, n)
