"""Tests of the diffusion prior network (fourd.nn.prior) and the point-cloud condition encoder."""

import pytest
import torch

from fourd.diffusion import GaussianDiffusion
from fourd.nn.condition import PointCloudEncoder, group_max_pool, kmeans_group
from fourd.nn.prior import PriorTransformer, timestep_embedding

SHAPE_DIM, PARTS, MOTION = 8, 3, 4
LATENT = SHAPE_DIM + PARTS * MOTION  # 20


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny matrices: one intra-op thread is much faster on the shared 2-core test machine; restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def tiny(layout="single", **kw):
    torch.manual_seed(0)
    kw = dict(layout=layout, shape_dim=SHAPE_DIM, num_parts=PARTS, motion_dim=MOTION, width=32, depth=2, heads=4) | kw
    return PriorTransformer(LATENT, **kw).eval()


@pytest.mark.parametrize("layout,shape_tokens", [("single", 1), ("tokenised", 1), ("tokenised", 2)])
@pytest.mark.parametrize("cond_dim", [None, 6])
def test_forward_shapes(layout, shape_tokens, cond_dim):
    model = tiny(layout, shape_tokens=shape_tokens, cond_dim=cond_dim)
    for b in (1, 5):
        x, s = torch.randn(b, LATENT), torch.rand(b)
        cond = None if cond_dim is None else torch.randn(b, 7, cond_dim)
        y = model(x, s, cond=cond)
        assert y.shape == (b, LATENT) and y.dtype == torch.float32 and torch.isfinite(y).all()
        h = model.forward_tokens(x, s, cond)
        n_latent = 1 if layout == "single" else shape_tokens + PARTS
        n_query = 1 if layout == "single" else n_latent
        assert h.shape == (b, 1 + n_latent + n_query, 32)
        if cond_dim is not None:
            assert model(x, s, cond=torch.randn(b, cond_dim)).shape == (b, LATENT)  # one pooled token
            assert model(x, s, cond=None).shape == (b, LATENT)


def test_output_depends_on_input_time_and_condition():
    model = tiny("tokenised", cond_dim=6)
    x, s, c = torch.randn(4, LATENT), torch.rand(4), torch.randn(4, 5, 6)
    y = model(x, s, c)
    assert not torch.allclose(y, model(x + 0.5, s, c))
    assert not torch.allclose(y, model(x, (s + 0.3) % 1, c))
    assert not torch.allclose(y, model(x, s, torch.randn(4, 5, 6)))


def test_tokenised_layout_roundtrip_order():
    """Latent chunk j is embedded as latent token j and read back from query j, in [s | m_1 .. m_K] order."""
    model = tiny("tokenised", shape_tokens=2)
    x = torch.arange(2 * LATENT, dtype=torch.float32).reshape(2, LATENT)
    with torch.no_grad():
        for lin_in in (model.shape_in, model.motion_in):
            lin_in.weight.zero_()
            lin_in.bias.zero_()
            lin_in.weight[0, 0] = 1.0  # channel 0 of token = first element of its chunk
        tokens = model.embed_latent(x)
    chunk = SHAPE_DIM // 2
    starts = [0, chunk] + [SHAPE_DIM + k * MOTION for k in range(PARTS)]
    assert torch.equal(tokens[:, :, 0], x[:, starts])
    with torch.no_grad():
        for lin_out, size in ((model.shape_out, chunk), (model.motion_out, MOTION)):
            lin_out.weight.zero_()
            lin_out.bias.copy_(torch.zeros(size))
            lin_out.weight[:, 0] = 1.0  # every element of chunk j = channel 0 of query j
        h = torch.arange(2 * (2 + PARTS), dtype=torch.float32).reshape(2, 2 + PARTS, 1) * torch.ones(1, 1, 32)
        flat = model.read_latent(h)
    sizes = [chunk, chunk] + [MOTION] * PARTS
    ref = torch.cat([h[:, j, :1].expand(-1, n) for j, n in enumerate(sizes)], dim=1)
    assert torch.equal(flat, ref)


@pytest.mark.parametrize("layout", ["single", "tokenised"])
def test_causal_mask_is_causal(layout):
    model = tiny(layout, shape_tokens=2, cond_dim=6)
    x, s, c = torch.randn(3, LATENT), torch.rand(3), torch.randn(3, 4, 6)
    h = model.forward_tokens(x, s, c)
    x2 = x.clone()
    x2[:, -MOTION:] += 1.0  # change the last part's motion feature (the last latent token)
    h2 = model.forward_tokens(x2, s, c)
    last_latent = 1 if layout == "single" else 2 + PARTS  # index of the changed token
    assert torch.allclose(h[:, :last_latent], h2[:, :last_latent], atol=1e-6)  # earlier tokens unchanged
    assert not torch.allclose(h[:, last_latent:], h2[:, last_latent:], atol=1e-4)  # it and later ones change
    assert not torch.allclose(model(x, s, c), model(x2, s, c))
    # with full attention the earlier tokens do change: the check above can fail
    full = tiny(layout, shape_tokens=2, cond_dim=6, causal=False)
    assert not torch.allclose(full.forward_tokens(x, s, c)[:, :last_latent],
                              full.forward_tokens(x2, s, c)[:, :last_latent], atol=1e-4)


def test_causal_attention_matches_naive_reference():
    """The model's attention layer equals an explicit masked-softmax reference."""
    model = tiny("tokenised")
    attn = model.blocks[0].attn
    for n in (3, 9):
        x = torch.randn(2, n, 32)
        heads, c = attn.heads, 32
        q = attn.q(x).view(2, n, heads, c // heads).transpose(1, 2)
        k, v = attn.kv(x).view(2, n, 2, heads, c // heads).permute(2, 0, 3, 1, 4)
        scores = q @ k.transpose(-1, -2) / (c // heads) ** 0.5
        mask = torch.ones(n, n).tril().bool()
        scores = scores.masked_fill(~mask, float("-inf"))
        ref = attn.out((scores.softmax(-1) @ v).transpose(1, 2).reshape(2, n, c))
        assert torch.allclose(attn(x, causal=True), ref, atol=1e-5)


def test_cond_mask_gives_null_condition_output():
    model = tiny("tokenised", cond_dim=6)
    x, s = torch.randn(4, LATENT), torch.rand(4)
    c1, c2 = torch.randn(4, 5, 6), torch.randn(4, 5, 6) * 3
    all_masked = torch.ones(4, dtype=torch.bool)
    y1 = model(x, s, c1, all_masked)
    y2 = model(x, s, c2, all_masked)
    assert torch.equal(y1, y2)  # masked: the condition's values do not matter at all
    assert torch.allclose(y1, model(x, s, None), atol=1e-5)  # and it is the null-condition output
    assert not torch.allclose(model(x, s, c1), model(x, s, c2))  # unmasked, the condition matters
    # a partial mask only affects the masked rows
    mask = torch.tensor([True, False, True, False])
    ym = model(x, s, c1, mask)
    assert torch.allclose(ym[mask], y1[mask], atol=1e-5)
    assert torch.allclose(ym[~mask], model(x, s, c1)[~mask], atol=1e-5)


def test_null_condition_is_learned():
    model = tiny("single", cond_dim=6).train()
    diffusion = GaussianDiffusion()
    loss = diffusion.training_loss(model, torch.randn(8, LATENT), cond=torch.randn(8, 2, 6), cond_mask_prob=1.0)
    loss.backward()
    assert model.null_cond.grad is not None and model.null_cond.grad.abs().sum() > 0


def test_guidance_scale_zero_with_prior_is_unconditional():
    model = tiny("tokenised", cond_dim=6)
    diffusion = GaussianDiffusion(num_train_timesteps=50)
    kw = dict(sampler="ddim", steps=4)
    a = diffusion.sample(model, (3, LATENT), cond=torch.randn(3, 4, 6), guidance_scale=0.0,
                         generator=torch.Generator().manual_seed(0), **kw)
    b = diffusion.sample(model, (3, LATENT), cond=torch.randn(3, 4, 6), guidance_scale=0.0,
                         generator=torch.Generator().manual_seed(0), **kw)
    assert torch.equal(a, b)
    u = diffusion.sample(model, (3, LATENT), generator=torch.Generator().manual_seed(0), **kw)
    assert torch.allclose(a, u, atol=1e-4)


def test_input_validation():
    model = tiny("single", cond_dim=6)
    x, s = torch.randn(2, LATENT), torch.rand(2)
    with pytest.raises(ValueError, match="x must be"):
        model(torch.randn(2, LATENT + 1), s)
    with pytest.raises(ValueError, match="s must be"):
        model(x, torch.rand(3))
    with pytest.raises(ValueError, match="cond must be"):
        model(x, s, torch.randn(2, 4, 5))
    with pytest.raises(ValueError, match="cond_mask must be"):
        model(x, s, torch.randn(2, 4, 6), torch.ones(2))
    with pytest.raises(ValueError, match="cond_dim=None"):
        tiny("single")(x, s, torch.randn(2, 6))
    with pytest.raises(ValueError, match="tokenised layout needs"):
        PriorTransformer(LATENT + 1, layout="tokenised", shape_dim=SHAPE_DIM, num_parts=PARTS, motion_dim=MOTION)
    with pytest.raises(ValueError, match="divisible by shape_tokens"):
        PriorTransformer(LATENT, layout="tokenised", shape_dim=SHAPE_DIM, num_parts=PARTS, motion_dim=MOTION,
                         shape_tokens=3)


def test_timestep_embedding():
    s = torch.tensor([0.0, 0.5, 1.0])
    e = timestep_embedding(s, 9, scale=10.0)
    assert e.shape == (3, 9)
    assert torch.allclose(e[0, :4], torch.ones(4)) and torch.allclose(e[0, 4:], torch.zeros(5))
    assert torch.allclose(e[1, 0], torch.cos(torch.tensor(5.0)))


def test_paper_size_defaults_build():
    model = PriorTransformer(256 + 40 * 64, cond_dim=128)
    assert model.width == 512 and len(model.blocks) == 12
    y = model(torch.randn(2, 2816), torch.rand(2), torch.randn(2, 4, 128))
    assert y.shape == (2, 2816)


# ---------------------------------------------------------------------------- condition encoder


def test_point_cloud_encoder_shapes_and_grad():
    torch.manual_seed(0)
    enc = PointCloudEncoder(16, 8, hidden=32)
    pts = torch.rand(3, 300, 3) - 0.5
    pts.requires_grad_(True)
    tok = enc(pts)
    assert tok.shape == (3, 8, 16) and torch.isfinite(tok).all()
    tok.sum().backward()
    assert pts.grad is not None and all(p.grad is not None for p in enc.parameters())
    # each cloud's tokens depend only on that cloud
    pts2 = pts.detach().clone()
    pts2[1] = torch.rand(300, 3) - 0.5
    tok2 = enc(pts2)
    assert torch.allclose(tok[[0, 2]], tok2[[0, 2]], atol=1e-6) and not torch.allclose(tok[1], tok2[1])
    with pytest.raises(ValueError, match="points must"):
        enc(torch.rand(3, 300, 2))
    with pytest.raises(ValueError, match="num_tokens"):
        enc(torch.rand(3, 5, 3))


def test_point_cloud_encoder_paper_size():
    enc = PointCloudEncoder(256, 32)
    assert enc(torch.rand(2, 2048, 3)).shape == (2, 32, 256)


@pytest.mark.parametrize("b,n,g", [(1, 10, 3), (2, 100, 7), (3, 257, 16)])
def test_kmeans_group_matches_naive_lloyd(b, n, g):
    torch.manual_seed(n)
    pts = torch.rand(b, n, 3)
    centres, assign = kmeans_group(pts, g, iters=3)
    for i in range(b):
        c = pts[i, torch.linspace(0, n - 1, g).round().long()].clone()
        for _ in range(3):
            a = torch.stack([((pts[i] - c[j]) ** 2).sum(-1) for j in range(g)], 1).argmin(1)
            c = torch.stack([pts[i][a == j].mean(0) if (a == j).any() else c[j] for j in range(g)])
        a = torch.stack([((pts[i] - c[j]) ** 2).sum(-1) for j in range(g)], 1).argmin(1)
        assert torch.allclose(centres[i], c, atol=1e-5)
        assert (assign[i] == a).float().mean() > 0.99  # ties at float precision may differ


@pytest.mark.parametrize("b,n,g,h", [(1, 6, 2, 3), (2, 50, 9, 5), (3, 200, 20, 8)])
def test_group_max_pool_matches_naive(b, n, g, h):
    torch.manual_seed(b)
    feat = torch.randn(b, n, h)
    assign = torch.randint(0, g - 1, (b, n))  # group g-1 stays empty
    out = group_max_pool(feat, assign, g)
    for i in range(b):
        for j in range(g):
            members = feat[i][assign[i] == j]
            ref = members.max(0).values if len(members) else torch.zeros(h)
            assert torch.equal(out[i, j], ref)


@pytest.mark.parametrize("layout", ["single", "tokenised"])
def test_prior_learns_to_denoise(layout):
    """A few hundred Adam steps on a small structured latent set cut the x0 loss well below its start."""
    model = tiny(layout, cond_dim=6).train()
    diffusion = GaussianDiffusion(num_train_timesteps=100)
    g = torch.Generator().manual_seed(0)
    data = torch.randn(4, LATENT, generator=g).repeat(16, 1)  # 4 distinct latents
    cond = torch.randn(4, 3, 6, generator=g).repeat(16, 1, 1)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    s_eval = torch.full((64,), 0.3)
    noise_eval = torch.randn(64, LATENT, generator=g)

    def eval_loss():
        with torch.no_grad():
            return diffusion.training_loss(model.eval(), data, cond=cond, s=s_eval, noise=noise_eval).item()

    start = eval_loss()
    model.train()
    for _ in range(150):
        loss = diffusion.training_loss(model, data, cond=cond, cond_mask_prob=0.1, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert eval_loss() < 0.3 * start
