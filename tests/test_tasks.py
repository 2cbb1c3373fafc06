import numpy as np
import pytest
import torch

from arnp_pyro.data import Normalizer, SchemaError, TaskConfig, TaskSet, read_kinematics_csv
from arnp_pyro.data.tasks import FEATURE_NAMES, N_FEATURES


def _tamper(sset, roles, after_t0, t0, col="y", delta=50.0):
    """A copy of the set where the given roles' values after t0 are moved."""
    f = sset.frames.copy()
    m = f["role"].isin(roles) & (f["t"] > t0 + 1e-9 if after_t0 else f["t"] <= t0 + 1e-9)
    f.loc[m, col] = f.loc[m, col] + delta
    out = type(sset)(f, sset.scenarios, sset.meta)
    return out


def test_shapes_and_masks(small_sim):
    ts = TaskSet(small_sim, TaskConfig())
    b = ts.batch(ts.eval_pairs[:5])
    assert b.xc.shape == (5, 31, 10, N_FEATURES) and b.xt.shape == (5, 40, 10, N_FEATURES)
    assert b.yc.shape == (5, 31, 2) and b.yt.shape == (5, 40, 2)
    assert b.mask_c.all() and b.mask_t.all()
    assert torch.allclose(b.yc[:, -1], torch.zeros(5, 2))  # y = 0 at t0
    assert torch.allclose(b.lead[0, [0, -1]], torch.tensor([0.1, 4.0]))
    assert len(FEATURE_NAMES) == N_FEATURES


def test_downsampling(small_sim):
    ts = TaskSet(small_sim, TaskConfig(stride=2, window=5))
    b = ts.batch(ts.eval_pairs[:3])
    assert b.xc.shape == (3, 16, 5, N_FEATURES) and b.xt.shape == (3, 20, 5, N_FEATURES)
    assert torch.allclose(b.lead[0, :2], torch.tensor([0.2, 0.4]))


@pytest.mark.parametrize("protocol", ["paper", "causal"])
def test_no_target_value_reaches_the_inputs(small_sim, protocol):
    cfg = TaskConfig(protocol=protocol, ego_features="yes")
    ts = TaskSet(small_sim, cfg)
    pairs = [p for p in ts.eval_pairs if abs(ts.tensors.t[p[0], p[1]] - 0.0) < 1e-6][:4]
    b0 = ts.batch(pairs)
    moved = TaskSet(_tamper(small_sim, ["ego"], True, 0.0), cfg).batch(pairs)
    assert torch.equal(b0.xc, moved.xc) and torch.equal(b0.xt, moved.xt)
    assert torch.equal(b0.yc, moved.yc)
    assert not torch.equal(b0.yt, moved.yt)  # the targets did move


def test_causal_uses_nothing_after_t0(small_sim):
    cfg = TaskConfig(protocol="causal")
    ts = TaskSet(small_sim, cfg)
    pairs = [p for p in ts.eval_pairs if abs(ts.tensors.t[p[0], p[1]] + 2.0) < 1e-6][:4]
    all_roles = [
        "ego",
        "front",
        "following",
        "target_front",
        "target_alongside",
        "target_following",
    ]
    b0 = ts.batch(pairs)
    for col in ("x", "y", "vx"):
        moved = TaskSet(_tamper(small_sim, all_roles, True, -2.0, col), cfg).batch(pairs)
        assert torch.equal(b0.xc, moved.xc) and torch.equal(b0.xt, moved.xt)
    # ...while the past does matter
    moved = TaskSet(_tamper(small_sim, ["target_front"], False, -2.0, "x", 1.0), cfg).batch(pairs)
    assert not torch.equal(b0.xc, moved.xc)


def test_paper_protocol_sees_neighbour_future_and_frame_is_fixed_at_t0(small_sim):
    cfg = TaskConfig(protocol="paper")
    ts = TaskSet(small_sim, cfg)
    assert not ts.use_ego
    pairs = ts.eval_pairs[:3]
    b0 = ts.batch(pairs)
    moved = TaskSet(_tamper(small_sim, ["target_front"], True, 10.0, "y", 0.0), cfg).batch(pairs)
    assert torch.equal(b0.xt, moved.xt)
    # neighbour dy is relative to the ego at t0: constant shift of the ego's past -> shift of dy
    i = FEATURE_NAMES.index("target_front_dy")
    p = FEATURE_NAMES.index("target_front_present")
    m = b0.xt[..., p] > 0
    k0 = [pp[1] for pp in pairs]
    ego_y0 = torch.tensor([ts.tensors.states[pp[0], kk, 0, 1] for pp, kk in zip(pairs, k0)])
    tf_y = b0.xt[..., i] + ego_y0[:, None, None]
    assert (tf_y[m] > ego_y0[:, None, None].expand_as(tf_y)[m] - 200).all()
    assert (b0.xt[..., FEATURE_NAMES.index("ego_present")] == 0).all()


def test_paper_protocol_refused_without_neighbours(tmp_path):
    import pandas as pd

    t = np.arange(120) * 0.1
    pd.DataFrame(
        {
            "veh_id": 1,
            "target_vel_x": -0.8 * np.exp(-((t - 6) ** 2) / 2),
            "target_vel_y": 8.0,
            "target_acc_x": 0.0,
            "target_acc_y": 0.0,
        }
    ).to_csv(tmp_path / "leftlc_a.csv", index=False)
    s = read_kinematics_csv(tmp_path / "leftlc_a.csv")
    with pytest.raises(SchemaError, match="'paper' protocol"):
        TaskSet(s, TaskConfig(protocol="paper"))
    ts = TaskSet(s, TaskConfig(protocol="causal"))
    assert ts.use_ego and len(ts.eval_pairs) > 0
    b = ts.batch(ts.eval_pairs[-1:])
    assert not b.mask_t.all()  # targets past the end are padded and masked


def test_normalizer_fit_on_train_only_and_roundtrip(small_sim):
    s = small_sim.with_split(seed=0)
    tr = TaskSet(s.split("train"))
    te = TaskSet(s.split("test"))
    n_tr = Normalizer.fit(tr)
    n_te = Normalizer.fit(te)
    assert n_tr.as_dict() != n_te.as_dict()
    b = tr.batch(tr.eval_pairs[:8])
    bn = n_tr.transform(b)
    assert torch.allclose(bn.yt * n_tr.y_scale_t(bn.yt), b.yt, atol=1e-5)
    pres = [i for i, n in enumerate(FEATURE_NAMES) if n.endswith("present")]
    assert torch.equal(bn.xt[..., pres], b.xt[..., pres])
    absent = b.xt[..., FEATURE_NAMES.index("target_alongside_present")] == 0
    assert (bn.xt[..., FEATURE_NAMES.index("target_alongside_dx")][absent] == 0).all()
    assert Normalizer(**n_tr.as_dict()) == n_tr
