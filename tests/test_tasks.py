import numpy as np
import pandas as pd
import pytest
import torch

from arnp_pyro.data import Normalizer, SchemaError, TaskConfig, TaskSet, read_kinematics_csv
from arnp_pyro.data.neighbours import SLOTS, side_grid
from arnp_pyro.data.tasks import FEATURE_NAMES, N_FEATURES, Batch, phase_of


def _at(ts, t0):
    return [p for p in ts.eval_pairs if abs(ts.tensors.t[p[0], p[1]] - t0) < 1e-6]


def test_shapes_and_masks(small_sim):
    ts = TaskSet(small_sim, TaskConfig())
    b = ts.batch(ts.eval_pairs[:5])
    assert b.xc.shape == (5, 31, 10, N_FEATURES) and b.xt.shape == (5, 40, 10, N_FEATURES)
    assert N_FEATURES == 9 * 5 + 1 and len(FEATURE_NAMES) == N_FEATURES
    assert b.yc.shape == (5, 31, 2) and b.yt.shape == (5, 40, 2)
    assert b.mask_c.all() and b.mask_t.all()
    assert torch.allclose(b.yc[:, -1], torch.zeros(5, 2))  # y = 0 at t0
    assert torch.allclose(b.lead[0, [0, -1]], torch.tensor([0.1, 4.0]))


def test_downsampling(small_sim):
    ts = TaskSet(small_sim, TaskConfig(stride=2, window=5))
    b = ts.batch(ts.eval_pairs[:3])
    assert b.xc.shape == (3, 16, 5, N_FEATURES) and b.xt.shape == (3, 20, 5, N_FEATURES)
    assert torch.allclose(b.lead[0, :2], torch.tensor([0.2, 0.4]))


def test_side_grid_by_hand():
    # ego in lane 2 at y = 0 (length 4); vehicles: own lane ahead/behind, left lane
    # ahead/alongside/behind, right lane alongside, one out of range
    ego_y, ego_len, ego_lane = np.array([0.0]), np.array([4.0]), np.array([2])
    y = np.array([[20.0, -15.0, 30.0, 1.0, -12.0, -1.0, 400.0]])
    length = np.full_like(y, 4.0)
    lane = np.array([[2, 2, 1, 1, 1, 3, 2]])
    pres = np.ones_like(y, bool)
    g = side_grid(ego_y, ego_len, ego_lane, y, length, lane, pres)[0]
    want = {
        "front": 0,
        "following": 1,
        "left_front": 2,
        "left_alongside": 3,
        "left_following": 4,
        "right_front": -1,
        "right_alongside": 5,
        "right_following": -1,
    }
    assert {s: int(g[i]) for i, s in enumerate(SLOTS)} == want
    # from lane 1 there is no left lane, and lane 2 is on the right
    g1 = side_grid(ego_y, ego_len, np.array([1]), y, length, lane, pres)[0]
    assert (g1[2:5] == -1).all() and g1[SLOTS.index("right_front")] == 0
    assert g1[SLOTS.index("front")] == 3 and g1[SLOTS.index("right_following")] == 1


def test_phase_of():
    assert phase_of("left", -4.5, 4.0) == "before"
    assert phase_of("left", -4.0, 4.0) == "crossing"
    assert phase_of("right", -0.1, 4.0) == "crossing"
    assert phase_of("right", 0.0, 4.0) == "after"
    assert phase_of("keep", -2.0, 4.0) == "keep"


def test_paper_protocol_follows_the_vehicles_chosen_at_t0(small_sim):
    ts = TaskSet(small_sim, TaskConfig(protocol="paper"))
    assert not ts.use_ego
    assert set(ts.kinds(ts.eval_pairs)) <= {"left", "right"}  # lane changes only
    pairs = _at(ts, -2.0)[:4]
    m = torch.tensor([p[0] for p in pairs])
    k0 = torch.tensor([p[1] for p in pairs])
    T = ts.tensors.ego_t.shape[1]
    win = (k0[:, None, None] + torch.arange(-5, 30)[None, :, None]).clamp(0, T - 1)
    ag = ts.slot_agents(m, k0, win)
    assert (ag == ag[:, :1, :1]).all()  # the same vehicles at every frame of every window
    # the target-lane roles sit on the side of the change, the other side is empty
    b = ts.batch(pairs)
    for i, (mi, _) in enumerate(pairs):
        other = "right" if ts.tensors.kind[mi] == "left" else "left"
        for r in ("front", "alongside", "following"):
            assert (b.xt[i, ..., FEATURE_NAMES.index(f"{other}_{r}_present")] == 0).all()
    assert (b.xt[..., FEATURE_NAMES.index("ego_present")] == 0).all()
    # positions are relative to the ego at t0: the ego's own track puts dy of a vehicle
    # right behind the ego near -(ego length + gap), never near 0 at every frame
    ego0 = ts.tensors.ego_t[m, k0]
    i = FEATURE_NAMES.index("front_dy")
    p = b.xt[..., FEATURE_NAMES.index("front_present")] > 0
    abs_y = b.xt[..., i] + ego0[:, None, None, 1]
    assert (abs_y[p] > ego0[:, 1, None, None].expand_as(abs_y)[p]).all()


def test_paper_protocol_refused_without_neighbours_or_changes(tmp_path, small_sim):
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
    keeps = small_sim.scenarios.assign(kind="keep", target_lane=small_sim.scenarios["origin_lane"])
    from arnp_pyro.data import ScenarioSet

    with pytest.raises(SchemaError, match="lane keeping only"):
        TaskSet(ScenarioSet(small_sim.tracks, keeps), TaskConfig(protocol="paper"))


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
    absent = b.xt[..., FEATURE_NAMES.index("left_alongside_present")] == 0
    assert (bn.xt[..., FEATURE_NAMES.index("left_alongside_dx")][absent] == 0).all()
    assert Normalizer(**n_tr.as_dict()) == n_tr


def test_moving_frame_inputs_do_not_change_when_every_vehicle_drives_faster(small_sim):
    """A Galilean boost (every vehicle +5 m/s along the road) leaves the moving-frame inputs as
    they are and moves the targets by 5 m/s x lead; in the road frame the inputs move."""
    from arnp_pyro.data import ScenarioSet

    tr = small_sim.tracks.copy()
    tr["vy"] = tr["vy"] + 5.0
    tr["y"] = tr["y"] + 5.0 * tr["t"]
    fast = ScenarioSet(tr, small_sim.scenarios)
    for moving in (True, False):
        cfg = TaskConfig(moving_frame=moving)
        a, b = TaskSet(small_sim, cfg), TaskSet(fast, cfg)
        pairs = a.eval_pairs[::37][:8]
        ba, bb = a.batch(pairs), b.batch(pairs)
        same = torch.allclose(ba.xc, bb.xc, atol=1e-4) and torch.allclose(ba.xt, bb.xt, atol=1e-4)
        assert same == moving
        lead = ba.lead  # [B, Nt] s
        assert torch.allclose(bb.yt[..., 1], ba.yt[..., 1] + 5.0 * lead * ba.mask_t, atol=1e-3)
        assert torch.allclose(bb.yt[..., 0], ba.yt[..., 0], atol=1e-5)


@pytest.mark.parametrize("name", ["arnp", "cv"])
def test_moving_frame_predictions_move_with_the_boost(small_sim, name):
    """What a model sees in the moving frame is the same after the boost, so its forecast in
    the road frame is the old one plus 5 m/s x lead, exactly (same seed)."""
    from arnp_pyro.data import Normalizer, ScenarioSet
    from arnp_pyro.inference import predict
    from arnp_pyro.models import build

    tr = small_sim.tracks.copy()
    tr["vy"] = tr["vy"] + 5.0
    tr["y"] = tr["y"] + 5.0 * tr["t"]
    fast = ScenarioSet(tr, small_sim.scenarios)
    cfg = TaskConfig(moving_frame=True)
    a, b = TaskSet(small_sim, cfg), TaskSet(fast, cfg)
    pairs = a.eval_pairs[::37][:6]
    ba, bb = a.batch(pairs), b.batch(pairs)
    norm = Normalizer.fit(a)
    na, nb = norm.transform(ba), norm.transform(bb)
    for k in ("xc", "xt", "yc"):
        assert torch.allclose(getattr(na, k), getattr(nb, k), atol=1e-4), k
    on = na.mask_t  # targets past the scenario's end are zeros that the frame moves: not seen
    assert torch.allclose(na.yt[on], nb.yt[on], atol=1e-4)
    assert torch.allclose(na.ego_state_t0[:, 2:], nb.ego_state_t0[:, 2:], atol=1e-5)  # velocity
    m = build(name, {"rnn_hidden": 16, "hidden": [32], "decoder_hidden": [32]} if name == "arnp"
              else {})  # fmt: skip
    m.normalizer = norm
    pa, pb = predict(m, ba, 4, seed=0), predict(m, bb, 4, seed=0)
    boost = torch.stack([torch.zeros_like(ba.lead), 5.0 * ba.lead], -1)  # [B, Nt, 2]
    assert torch.allclose(pb.loc, pa.loc + boost, atol=1e-3)
    assert torch.allclose(pb.scale, pa.scale, atol=1e-5)
    if name == "cv":  # constant velocity in the moving frame is constant velocity on the road
        road = predict(m, TaskSet(small_sim, TaskConfig()).batch(pairs), 4, seed=0)
        assert torch.allclose(pa.loc, road.loc, atol=1e-3)


def test_normaliser_standardises_present_features_only(small_sim):
    """Each group's four values are standardised where its presence flag is set and 0 where it
    is not; the flags and the time feature pass through as they are."""
    from arnp_pyro.data.tasks import N_GROUPS

    tr = TaskSet(small_sim.with_split(seed=0).split("train"))
    n = Normalizer.fit(tr)
    b = tr.batch(tr.eval_pairs[:32])
    x = torch.cat([b.xc, b.xt], 1)  # [B, N, L, F]
    out = n._xt(x)
    mean, std = torch.tensor(n.x_mean), torch.tensor(n.x_std)
    for r in range(N_GROUPS):
        flag = x[..., 5 * r + 4]
        assert FEATURE_NAMES[5 * r + 4].endswith("_present")
        assert torch.equal(out[..., 5 * r + 4], flag)
        for c in range(5 * r, 5 * r + 4):
            want = torch.where(flag > 0.5, (x[..., c] - mean[c]) / std[c], 0.0)
            assert torch.allclose(out[..., c], want, atol=1e-6)
    assert torch.equal(out[..., -1], x[..., -1])  # time from t0
    assert (x[..., 4 : 5 * N_GROUPS : 5] == 0).any() and (x[..., 4 : 5 * N_GROUPS : 5] == 1).any()


def test_normaliser_in_chunks_is_the_moments_of_the_present_entries(small_sim):
    """The normaliser accumulated a few tasks at a time (bounded memory) is the mean and s.d.
    of each feature over the entries where its group is present, and the RMS of the outputs,
    computed here directly over one batch of all the tasks."""
    import numpy as np

    from arnp_pyro.data import Normalizer
    from arnp_pyro.data.tasks import N_FEATURES, N_GROUPS, _in_frame

    ts = TaskSet(small_sim, TaskConfig(protocol="causal"))
    b = ts.batch(ts.eval_pairs)
    x = np.concatenate([b.xc.flatten(0, 2).numpy(), b.xt.flatten(0, 2).numpy()]).astype(float)
    mean, std = np.zeros(N_FEATURES), np.ones(N_FEATURES)
    for r in range(N_GROUPS):
        p = x[:, r * 5 + 4] > 0.5
        if p.sum() >= 2:
            mean[r * 5 : r * 5 + 4] = x[p, r * 5 : r * 5 + 4].mean(0)
            std[r * 5 : r * 5 + 4] = np.maximum(x[p, r * 5 : r * 5 + 4].std(0, ddof=1), 1e-3)
    yc, yt = _in_frame(b)
    y = np.concatenate([yt[b.mask_t].numpy(), yc[b.mask_c].numpy()]).astype(float)
    assert std[:20].min() < 0.9 or std[:20].max() > 1.1  # real moments, not the defaults
    for chunk in (7, 100_000):
        n = Normalizer.fit(ts, chunk=chunk)
        np.testing.assert_allclose(n.x_mean, mean, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(n.x_std, std, rtol=1e-9)
        np.testing.assert_allclose(n.y_scale, np.sqrt((y**2).mean(0)), rtol=1e-9)


_TENSORS = ("ego_t", "valid_t", "t_t", "agents_t", "present_t", "causal_t", "paper_t")


@pytest.mark.parametrize("protocol", ["causal", "paper", "causal-ego"])
def test_task_set_built_in_parts_or_from_a_folder_is_the_one_built_whole(
    small_sim, tmp_path, protocol
):
    """Built a few scenarios at a time, in memory or read part by part from a saved folder
    (the bounded-memory path of large sets): the same tensors, tasks and scenarios table."""
    cfg = TaskConfig(protocol=protocol)
    whole = TaskSet(small_sim, cfg, part=len(small_sim))
    small_sim.save(tmp_path / "s")
    for ts in (TaskSet(small_sim, cfg, part=5), TaskSet(tmp_path / "s", cfg, part=1),
               TaskSet(str(tmp_path / "s"), cfg, part=5)):  # fmt: skip
        for k in _TENSORS:
            assert torch.equal(getattr(ts.tensors, k), getattr(whole.tensors, k)), k
        assert ts.tensors.ids == whole.tensors.ids and ts.tensors.kind == whole.tensors.kind
        assert ts.tensors.has_neighbours == whole.tensors.has_neighbours
        assert ts.train_pairs == whole.train_pairs and ts.eval_pairs == whole.eval_pairs
        pd.testing.assert_frame_equal(ts.scenarios, whole.scenarios)
        b, w = ts.batch(ts.eval_pairs[::7]), whole.batch(whole.eval_pairs[::7])
        assert torch.equal(b.xt, w.xt) and torch.equal(b.yt, w.yt)
    if protocol == "paper":
        assert (whole.scenarios["kind"] != "keep").all() and len(whole) < len(small_sim)


def test_task_set_keeps_no_tracks_table(small_sim):
    """The tracks table is not held by the task set (its memory is the tensors')."""
    import gc
    import weakref

    from arnp_pyro.data import ScenarioSet

    s = ScenarioSet(small_sim.tracks.copy(), small_sim.scenarios)
    ref = weakref.ref(s.tracks)
    ts = TaskSet(s, TaskConfig())
    del s
    gc.collect()
    assert ref() is None and len(ts.scenarios) == len(small_sim)


def test_task_set_from_a_folder_refuses_like_one_in_memory(tmp_path, small_sim):
    keeps = small_sim.scenarios.assign(kind="keep", target_lane=small_sim.scenarios["origin_lane"])
    from arnp_pyro.data import ScenarioSet

    ScenarioSet(small_sim.tracks, keeps).save(tmp_path / "keeps")
    with pytest.raises(SchemaError, match="lane keeping only"):
        TaskSet(tmp_path / "keeps", TaskConfig(protocol="paper"))
    with pytest.raises(SchemaError, match="not a scenario-set folder"):
        TaskSet(tmp_path / "nothing", TaskConfig())


def _reference_inputs(ts, pairs) -> torch.Tensor:
    """The batch inputs x [B, N, L, F] built the plain way (gather, concatenate, mask), as the
    task builder did before it wrote them in place: the reference of the test below."""
    c, st = ts.config, ts.tensors
    m = torch.tensor([p[0] for p in pairs])
    k0 = torch.tensor([p[1] for p in pairs])
    T = st.ego_t.shape[1]
    pts = torch.cat([k0[:, None] - c.n_context + 1 + torch.arange(c.n_context),
                     k0[:, None] + 1 + torch.arange(c.n_target)], dim=1)  # fmt: skip
    win = pts[:, :, None] - (c.window - 1) + torch.arange(c.window)
    winc = win.clamp(0, T - 1)
    valid = (win >= 0) & (win < T) & st.valid_t[m[:, None, None], winc]
    after = win > k0[:, None, None]
    ag = ts.slot_agents(m, k0, winc)
    S = st.agents_t[ag, winc[..., None]]
    P = st.present_t[ag, winc[..., None]] & valid[..., None]
    if c.protocol != "paper":
        P = P & ~after[..., None]
    Pe = valid & ~after if ts.use_ego else torch.zeros_like(valid)
    S = torch.cat([S, st.ego_t[m[:, None, None], winc][..., None, :]], dim=-2)
    P = torch.cat([P, Pe[..., None]], dim=-1)
    ego0 = st.ego_t[m, k0]
    rel = S.clone()
    rel[..., 0] = S[..., 0] - ego0[:, None, None, None, 0]
    rel[..., 1] = S[..., 1] - ego0[:, None, None, None, 1]
    tau = (win - k0[:, None, None]).float() * c.dt
    if c.moving_frame:
        v0 = ego0[:, None, None, None, 3]
        rel[..., 1] = rel[..., 1] - v0 * tau[..., None]
        rel[..., 3] = rel[..., 3] - v0
    feats = torch.cat([rel, P[..., None].float()], dim=-1) * P[..., None].float()
    return torch.cat([feats.flatten(-2), (tau / c.horizon_s)[..., None]], dim=-1)


#: every protocol and the options that change how inputs are built
TASK_OPTIONS = [{}, {"protocol": "paper"}, {"protocol": "causal-ego"}, {"moving_frame": True},
                {"stride": 2, "window": 5, "ego_features": "no"}]  # fmt: skip


@pytest.mark.parametrize("kw", TASK_OPTIONS)
def test_inputs_written_in_place_are_the_plain_ones(small_sim, kw):
    """The batch's inputs, written into one tensor in place, equal bit for bit those built by
    gathering and concatenating (the reference above), at every protocol and option, the
    earliest and the latest t0 included."""
    ts = TaskSet(small_sim, TaskConfig(**kw))
    pairs = ts.train_pairs[::5] + ts.eval_pairs[:3] + ts.eval_pairs[-3:]
    b, ref = ts.batch(pairs), _reference_inputs(ts, pairs)
    x = torch.cat([b.xc, b.xt], dim=1)
    assert x.shape == ref.shape and torch.equal(x, ref)
    assert torch.equal(x.view(-1, N_FEATURES).isnan().any(0), torch.zeros(N_FEATURES, dtype=bool))


@pytest.mark.parametrize("kw", TASK_OPTIONS)
def test_last_frame_only_batch_is_the_full_batch_last_window_frame(small_sim, kw):
    """The closed forms' light batch: each window cut to its point's own frame, bit for bit the
    full batch's last window frame, and every other field the same."""
    ts = TaskSet(small_sim, TaskConfig(**kw))
    pairs = ts.train_pairs[::5] + ts.eval_pairs[:3] + ts.eval_pairs[-3:]
    full, light = ts.batch(pairs), ts.batch(pairs, last_frame_only=True)
    assert light.xc.shape[2] == light.xt.shape[2] == 1
    assert torch.equal(light.xc, full.xc[:, :, -1:]) and torch.equal(light.xt, full.xt[:, :, -1:])
    for name, v in full.__dict__.items():
        if name not in ("xc", "xt"):
            w = getattr(light, name)
            assert torch.equal(v, w) if isinstance(v, torch.Tensor) else v == w, name


@pytest.mark.parametrize(
    "bad, where",
    [
        ({(0, 3, 2, 1): float("nan")}, [0, 3, 2, 1]),
        ({(1, 0, 0, 0): float("inf")}, [1, 0, 0, 0]),
        ({(0, 1, 0, 0): float("inf"), (0, 2, 0, 0): -float("inf")}, [0, 1, 0, 0]),  # sum NaN
    ],
)
def test_check_finite_names_the_first_non_finite_entry(small_sim, bad, where):
    ts = TaskSet(small_sim, TaskConfig())
    b = ts.batch(ts.eval_pairs[:4])
    xt = b.xt.clone()
    for idx, v in bad.items():
        xt[idx] = v
    with pytest.raises(
        ValueError,
        match=rf"batch.xt holds a non-finite value at index \[{', '.join(map(str, where))}\]",
    ):
        Batch(**{**b.__dict__, "xt": xt}).check_finite()


def test_check_finite_passes_finite_values_whose_sum_overflows(small_sim):
    """Finite entries so large that their float32 sum is infinite are finite: no error."""
    ts = TaskSet(small_sim, TaskConfig())
    b = ts.batch(ts.eval_pairs[:4])
    xt = torch.full_like(b.xt, 3e38)
    assert not torch.isfinite(xt.sum())
    Batch(**{**b.__dict__, "xt": xt}).check_finite()
    b.check_finite()
