"""The neural parts (plain torch): attention blocks, decoder scale."""

import pytest
import torch
from torch.nn.attention import SDPBackend, sdpa_kernel

from arnp_pyro.nn import Attention, GaussianDecoder, WindowEncoder
from arnp_pyro.nn.encoders import sliding_frames


@pytest.mark.parametrize("residual", [True, False])
def test_multihead_ignores_masked_keys_and_survives_an_empty_context(residual):
    torch.manual_seed(0)
    att = Attention("multihead", 8, 16, n_heads=4, residual=residual)
    q, k, v = torch.randn(2, 5, 8), torch.randn(2, 7, 8), torch.randn(2, 7, 16)
    mask = torch.tensor([[True] * 4 + [False] * 3, [True] * 7])
    out = att(q, k, v, mask)  # [2, 5, 16]
    k2, v2 = k.clone(), v.clone()
    k2[0, 4:], v2[0, 4:] = 1e3, -1e3  # what sits behind the mask must not matter
    assert torch.allclose(att(q, k2, v2, mask), out, atol=1e-6)
    assert not torch.allclose(out[1], att(q, k, v2 * 2, mask)[1])
    empty = att(q, k, v, torch.zeros(2, 7, dtype=torch.bool))
    assert torch.isfinite(empty).all()
    if residual:  # the block around the attention: its query alone, normalised
        u = att.ln1(att.wq(q))
        assert torch.allclose(empty, att.ln2(u + torch.relu(att.wo(u))), atol=1e-6)
    else:
        assert torch.allclose(empty, att.wo.bias.expand_as(empty))


def test_residual_block_is_layer_normalised():
    torch.manual_seed(1)
    att = Attention("multihead", 4, 32, n_heads=8)
    out = att(torch.randn(3, 6, 4) * 50, torch.randn(3, 9, 4), torch.randn(3, 9, 32) * 50)
    assert torch.allclose(out.mean(-1), torch.zeros(3, 6), atol=1e-5)
    assert torch.allclose(out.std(-1, unbiased=False), torch.ones(3, 6), atol=1e-3)


def test_decoder_scale_floor():
    dec = GaussianDecoder(3, 2, (8,), min_scale=0.1)
    with torch.no_grad():
        dec.net[-1].bias[2:] = -50.0
        dec.net[-1].weight.zero_()
    _, scale = dec(torch.randn(4, 5, 3))
    assert torch.allclose(scale, torch.full_like(scale, 0.1))
    with pytest.raises(ValueError, match="min_scale"):
        GaussianDecoder(3, 2, (8,), min_scale=1.0)


def test_decoder_by_blocks_is_the_mlp_on_the_concatenation():
    torch.manual_seed(0)
    dec = GaussianDecoder(5 + 3 + 4, 2, (16, 16))
    ht, r, z = torch.randn(2, 7, 5), torch.randn(2, 7, 3), torch.randn(6, 2, 1, 4)  # z: S = 6
    loc, scale = dec(ht, r, z)  # [6, 2, 7, 2]
    x = torch.cat([ht.expand(6, 2, 7, 5), r.expand(6, 2, 7, 3), z.expand(6, 2, 7, 4)], -1)
    out = dec.net(x)  # the plain MLP on the concatenated inputs
    assert loc.shape == (6, 2, 7, 2)
    assert torch.allclose(loc, out[..., :2], atol=1e-6)
    assert torch.allclose(
        scale, 0.01 + 0.99 * torch.nn.functional.softplus(out[..., 2:]), atol=1e-6
    )
    with pytest.raises(ValueError, match="decoder inputs have 8 features"):
        dec(ht, r)


def _textbook_read(q, k, v, mask):
    """softmax over the valid keys of q k^T / sqrt(d), times v; zeros where no key is valid."""
    logits = q @ k.transpose(-1, -2) / q.shape[-1] ** 0.5  # [..., Nq, Nk]
    w = torch.softmax(logits.masked_fill(~mask[..., None, :], float("-inf")), -1)
    return torch.nan_to_num(w, nan=0.0) @ v


@pytest.mark.parametrize("backend", [SDPBackend.MATH, SDPBackend.FLASH_ATTENTION])
@pytest.mark.parametrize("kind", ["dot", "multihead"])
def test_fused_attention_is_the_textbook_softmax_read(kind, backend):
    """Torch's reference kernel and its fused CPU kernel (4-D inputs: [B, heads, N, d]) alike."""
    torch.manual_seed(2)
    att = Attention(kind, 8, 8, n_heads=2, residual=False)
    lead = (1, 3) if kind == "dot" else (3,)  # multihead adds the heads' dim itself
    q, k, v = torch.randn(*lead, 5, 8), torch.randn(*lead, 6, 8), torch.randn(*lead, 6, 8)
    k.requires_grad_(True)
    mask = torch.tensor([[True] * 6, [True, False] * 3, [False] * 6])  # full, half, empty
    with sdpa_kernel([backend]):
        out = att(q, k, v, mask)  # [*lead, 5, 8]
    if kind == "dot":
        ref = _textbook_read(q, k, v, mask)
    else:  # two heads of 4, each read by the textbook, then the output projection
        qp, kp, vp = att.wq(q), att.wk(k), att.wv(v)
        heads = [
            _textbook_read(qp[..., h], kp[..., h], vp[..., h], mask)
            for h in (slice(0, 4), slice(4, 8))
        ]
        ref = att.wo(torch.cat(heads, -1))
    assert torch.allclose(out, ref, atol=1e-5)
    (grad,) = torch.autograd.grad(out.sum(), k)
    grad = grad.reshape(3, 6, 8)
    assert torch.isfinite(grad).all()  # the empty task's softmax is never 0/0, even backward
    assert torch.equal(grad[2], torch.zeros_like(grad[2]))  # and its keys get no gradient
    assert torch.equal(grad[1, 1::2], torch.zeros_like(grad[1, 1::2]))  # nor the masked ones


def test_fused_attention_broadcasts_a_mask_over_sample_dims():
    torch.manual_seed(3)
    att = Attention("multihead", 8, 16, n_heads=4)
    q, k, v = torch.randn(4, 2, 5, 8), torch.randn(2, 7, 8), torch.randn(2, 7, 16)  # S = 4
    mask = torch.tensor([[True] * 3 + [False] * 4, [False] * 7])  # [B, Nk]
    out = att(q, k.expand(4, 2, 7, 8), v.expand(4, 2, 7, 16), mask)  # [S, B, Nq, dv]
    for s in range(4):
        assert torch.allclose(out[s], att(q[s], k, v, mask), atol=1e-6)


def _sliding(frames, L):
    """The windows [B, N, L, F] of L frames sliding over frames [B, N+L-1, F]."""
    return frames.unfold(1, L, 1).transpose(-1, -2).contiguous()


def _rnn_last(enc, x):
    """Φ by torch's own module: the last hidden state of each window, [B, N, H]."""
    out, _ = enc.rnn(x.reshape(-1, *x.shape[-2:]))
    return out[:, -1].reshape(*x.shape[:-2], -1)


@pytest.mark.parametrize("cell", ["gru", "lstm"])
def test_window_encoder_on_sliding_windows_is_torchs_rnn(cell, monkeypatch):
    # one input projection per frame, shared by the windows that hold it, must give nn.GRU's /
    # nn.LSTM's last state and parameter gradients; the module itself is not called
    torch.manual_seed(0)
    B, N, L, F = 3, 7, 5, 6
    frames = torch.randn(B, N + L - 1, F)
    frames[:, :3] = 0.0  # frames before the track begins: zeros, as the task builder pads
    x = _sliding(frames, L)  # [B, N, L, F]
    enc = WindowEncoder(F, 8, cell)
    want = _rnn_last(enc, x)
    want.pow(2).sum().backward()
    want_grads = [p.grad.clone() for p in enc.parameters()]
    enc.zero_grad()

    def not_called(*a, **k):
        raise AssertionError("the shared path fell back to the module")

    monkeypatch.setattr(enc.rnn, "forward", not_called)
    got = enc(x)
    got.pow(2).sum().backward()
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
    for p, g in zip(enc.parameters(), want_grads):
        torch.testing.assert_close(p.grad, g, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("layers,slide", [(1, False), (2, True)])
def test_window_encoder_falls_back_where_windows_do_not_slide(layers, slide):
    torch.manual_seed(1)
    B, N, L, F = 2, 6, 4, 5
    x = _sliding(torch.randn(B, N + L - 1, F), L) if slide else torch.randn(B, N, L, F)
    enc = WindowEncoder(F, 8, "gru", layers)
    torch.testing.assert_close(enc(x), _rnn_last(enc, x), rtol=1e-5, atol=1e-6)


def test_sliding_frames_reads_the_windows_back_and_refuses_others():
    frames = torch.randn(2, 9, 3)
    x = _sliding(frames, 4)  # [2, 6, 4, 3]
    assert torch.equal(sliding_frames(x), frames)
    y = x.clone()
    y[1, 3, 0, 2] += 1.0  # one entry of one window differs from its neighbour's copy
    assert sliding_frames(y) is None
    assert sliding_frames(x[:, :, -1:]) is None  # one-frame windows: nothing to share


@pytest.mark.parametrize("protocol", ["paper", "causal"])
def test_task_windows_slide_so_the_encoder_shares_their_frames(small_sim, protocol):
    # a task's points are consecutive frames and each frame's features do not depend on the
    # window that holds it: the batches the models train on take the shared path
    from arnp_pyro.data import TaskConfig, TaskSet

    ts = TaskSet(small_sim, TaskConfig(protocol=protocol))
    b = ts.batch(ts.sample_pairs(8, torch.Generator().manual_seed(0)))
    x = torch.cat([b.xc, b.xt], dim=1)  # [B, Nc+Nt, L, F], as ARNP's encode
    frames = sliding_frames(x)
    assert frames is not None
    assert torch.equal(_sliding(frames, x.shape[2]), x)


def test_window_encoder_without_shared_frames_runs_the_module(monkeypatch):
    # the benchmark's comparison (bench/steps.py, pyro_loss_module_rnn) switches the sharing off
    x = _sliding(torch.randn(2, 8, 3), 4)
    enc = WindowEncoder(3, 4, "gru")
    calls = []
    forward = enc.rnn.forward
    monkeypatch.setattr(enc.rnn, "forward", lambda *a: calls.append(1) or forward(*a))
    enc(x)
    assert not calls
    enc.share_frames = False
    torch.testing.assert_close(enc(x), _rnn_last(enc, x), rtol=1e-5, atol=1e-6)
    assert len(calls) == 2  # the encoder's call, then the reference's


def test_window_encoder_off_the_cpu_keeps_the_module(monkeypatch):
    # the shared path was measured on the CPU only: elsewhere (cuDNN on CUDA; here `meta`
    # tensors, which need no device) the module's own kernel runs
    enc = WindowEncoder(3, 4, "gru").to("meta")
    x = _sliding(torch.randn(2, 8, 3), 4).to("meta")
    calls = []
    forward = enc.rnn.forward
    monkeypatch.setattr(enc.rnn, "forward", lambda *a: calls.append(1) or forward(*a))
    assert enc(x).shape == (2, 5, 4) and enc(x).device.type == "meta"
    assert len(calls) == 2
