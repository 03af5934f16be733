"""Tests of fourd.diffusion: schedules, forward noising, samplers on a known 2-D distribution, guidance."""

import math

import pytest
import torch
from torch import nn

from fourd.diffusion import SCHEDULES, GaussianDiffusion, get_schedule


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny matrices: one intra-op thread is much faster on the shared 2-core test machine; restored after."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)

# ---------------------------------------------------------------------------- a tiny denoiser (same interface)


class TinyDenoiser(nn.Module):
    """MLP denoiser with an optional vector condition and a learned null condition (for CFG)."""

    def __init__(self, dim=2, hidden=128, cond_dim=None, freqs=8):
        super().__init__()
        self.freqs = freqs
        self.cond_dim = cond_dim
        in_dim = dim + 2 * freqs + (hidden if cond_dim else 0)
        if cond_dim:
            self.cond_proj = nn.Linear(cond_dim, hidden)
            self.null = nn.Parameter(torch.randn(hidden))
        self.net = nn.Sequential(
            nn.Linear(in_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
            nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, dim),
        )

    def forward(self, x, s, cond=None, cond_mask=None):
        f = torch.arange(self.freqs, dtype=x.dtype) * 1.0
        ang = s[:, None] * (2.0 ** f)[None] * math.pi
        h = [x, torch.sin(ang), torch.cos(ang)]
        if self.cond_dim:
            null = self.null.expand(x.shape[0], -1)
            if cond is None:
                c = null
            else:
                c = self.cond_proj(cond)
                if cond_mask is not None:
                    c = torch.where(cond_mask[:, None], null, c)
            h.append(c)
        return x + self.net(torch.cat(h, dim=-1))  # residual: near-identity at small s is easy to learn


MEANS = torch.tensor([[-2.0, 0.0], [2.0, 0.0], [0.0, 2.5]])
WEIGHTS = torch.tensor([0.5, 0.3, 0.2])
STD = 0.25


def sample_mixture(n, generator):
    comp = torch.multinomial(WEIGHTS, n, replacement=True, generator=generator)
    return MEANS[comp] + STD * torch.randn(n, 2, generator=generator)


def mixture_stats(x):
    d = torch.cdist(x, MEANS)
    comp = d.argmin(dim=1)
    weights = torch.bincount(comp, minlength=3).float() / len(x)
    inf = torch.full((2,), float("inf"))
    means = torch.stack([x[comp == k].mean(0) if (comp == k).sum() > 1 else inf for k in range(3)])
    stds = torch.stack([x[comp == k].std(0).mean() if (comp == k).sum() > 1 else inf[0] for k in range(3)])
    return weights, means, stds


@pytest.fixture(scope="module")
def trained_mixture_model():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    diffusion = GaussianDiffusion(schedule="cosine", objective="x0", num_train_timesteps=1000)
    model = TinyDenoiser()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    steps = 1500
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    for _ in range(steps):
        x0 = sample_mixture(512, g)
        loss = diffusion.training_loss(model, x0, generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    model.eval()
    return diffusion, model


# ---------------------------------------------------------------------------- schedules


@pytest.mark.parametrize("name", sorted(SCHEDULES))
def test_schedule_monotone_and_endpoints(name):
    fn = get_schedule(name)
    s = torch.linspace(0, 1, 2001)
    ab = fn(s)
    assert ab.shape == s.shape and ab.dtype == s.dtype
    assert torch.all(ab[1:] <= ab[:-1])  # monotone non-increasing
    assert torch.all(ab[1:-1][::100] < ab[:-2][::100])  # and really decreasing inside
    assert ab[0] > 0.9999 and ab[0] < 1.0
    assert ab[-1] < 1e-4 and ab[-1] > 0.0
    assert torch.all((ab > 0) & (ab < 1))
    # float64 input gives float64 output, same values
    assert torch.allclose(fn(s.double()).float(), ab)


def test_get_schedule_unknown_and_kwargs():
    with pytest.raises(ValueError, match="unknown noise schedule"):
        get_schedule("nope")
    s = torch.tensor([0.3])
    assert not torch.allclose(get_schedule("sigmoid", tau=0.5)(s), get_schedule("sigmoid")(s))


def test_cosine_matches_formula():
    s = torch.rand(50, dtype=torch.float64) * 0.98 + 0.01
    o = 0.008
    ref = torch.cos((s + o) / (1 + o) * math.pi / 2) ** 2 / math.cos(o / (1 + o) * math.pi / 2) ** 2
    assert torch.allclose(get_schedule("cosine")(s), ref)


# ---------------------------------------------------------------------------- forward process


@pytest.mark.parametrize("s_value", [0.1, 0.5, 0.9])
def test_q_sample_statistics(s_value):
    diffusion = GaussianDiffusion(schedule="linear")
    g = torch.Generator().manual_seed(1)
    n, d = 40000, 3
    x0 = torch.tensor([1.5, -0.5, 3.0]).expand(n, d).contiguous()
    s = torch.full((n,), s_value)
    xs = diffusion.q_sample(x0, s, generator=g)
    ab = float(diffusion.alpha_bar(torch.tensor([s_value]))[0])
    assert torch.allclose(xs.mean(0), math.sqrt(ab) * x0[0], atol=0.03)
    assert torch.allclose(xs.std(0), torch.full((d,), math.sqrt(1 - ab)), atol=0.02)
    # explicit noise: exact formula
    noise = torch.randn(n, d, generator=g)
    ref = math.sqrt(ab) * x0 + math.sqrt(1 - ab) * noise
    assert torch.allclose(diffusion.q_sample(x0, s, noise), ref, atol=1e-5)


def test_q_sample_shape_errors():
    diffusion = GaussianDiffusion()
    with pytest.raises(ValueError, match="s must be"):
        diffusion.q_sample(torch.zeros(4, 2), torch.zeros(3))
    with pytest.raises(ValueError, match="noise must match"):
        diffusion.q_sample(torch.zeros(4, 2), torch.zeros(4), torch.zeros(4, 3))


def test_training_loss_is_mse_against_target():
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(8, 5, generator=g)
    s = torch.rand(8, generator=g)
    noise = torch.randn(8, 5, generator=g)
    zero_model = lambda x, s, cond=None, cond_mask=None: torch.zeros_like(x)  # noqa: E731
    for objective, target in (("x0", x0), ("eps", noise)):
        diffusion = GaussianDiffusion(objective=objective)
        loss = diffusion.training_loss(zero_model, x0, s=s, noise=noise)
        assert loss.ndim == 0
        assert torch.allclose(loss, (target**2).mean())


def test_training_loss_cond_mask_prob():
    seen = []

    def model(x, s, cond=None, cond_mask=None):
        seen.append(cond_mask.clone())
        return torch.zeros_like(x)

    diffusion = GaussianDiffusion()
    g = torch.Generator().manual_seed(0)
    x0, cond = torch.randn(4000, 2), torch.randn(4000, 3)
    for p in (0.0, 0.25, 1.0):
        diffusion.training_loss(model, x0, cond=cond, cond_mask_prob=p, generator=g)
        assert seen[-1].dtype == torch.bool and seen[-1].shape == (4000,)
        assert abs(seen[-1].float().mean().item() - p) < 0.03


def test_train_and_sampling_times_grid():
    diffusion = GaussianDiffusion(num_train_timesteps=100)
    s = diffusion.sample_train_times(5000, generator=torch.Generator().manual_seed(0))
    assert s.min() >= 0.01 and s.max() <= 1.0
    assert torch.allclose(s * 100, torch.round(s * 100), atol=1e-4)
    t = diffusion.sampling_times(7)
    assert t.shape == (8,) and t[0] == 1.0 and t[-1] == 0.0 and torch.all(t[1:] < t[:-1])
    with pytest.raises(ValueError, match="cannot exceed"):
        diffusion.sampling_times(101)
    cont = GaussianDiffusion(num_train_timesteps=0)
    assert torch.allclose(cont.sampling_times(4), torch.tensor([1.0, 0.75, 0.5, 0.25, 0.0]))


# ---------------------------------------------------------------------------- samplers on a known distribution


@pytest.mark.parametrize("sampler,steps,eta", [("ddpm", 100, 0.0), ("ddim", 50, 0.0), ("ddim", 50, 1.0)])
def test_samplers_recover_gaussian_mixture(trained_mixture_model, sampler, steps, eta):
    diffusion, model = trained_mixture_model
    g = torch.Generator().manual_seed(123)
    x = diffusion.sample(model, (2000, 2), sampler=sampler, steps=steps, eta=eta, generator=g)
    assert x.shape == (2000, 2) and torch.isfinite(x).all()
    weights, means, stds = mixture_stats(x)
    assert torch.allclose(weights, WEIGHTS, atol=0.05), weights
    assert torch.allclose(means, MEANS, atol=0.15), means
    # each mode keeps a spread (not collapsed to a point, not blurred into the others); a tiny trained
    # x0-model shrinks modes a little under stochastic samplers, the exact denoiser below checks the spread
    assert torch.all(stds > 0.4 * STD) and torch.all(stds < 1.6 * STD), stds


class ExactMixtureDenoiser:
    """The Bayes-optimal x0 predictor E[x0 | x_s] of the Gaussian mixture, in closed form."""

    def __init__(self, diffusion):
        self.diffusion = diffusion

    def __call__(self, x, s, cond=None, cond_mask=None):
        x64 = x.double()
        ab = self.diffusion.alpha_bar(s.double())[:, None, None]  # (B, 1, 1)
        a, var_noise = ab.sqrt(), 1.0 - ab
        v = a**2 * STD**2 + var_noise  # (B, 1, 1) per-component isotropic variance of x_s
        mu = MEANS.double()[None]  # (1, 3, 2)
        diff = x64[:, None, :] - a * mu  # (B, 3, 2)
        logp = torch.log(WEIGHTS.double())[None] - 0.5 * (diff**2).sum(-1) / v[..., 0] - torch.log(v[..., 0])
        r = torch.softmax(logp, dim=1)  # (B, 3)
        post = mu + (a * STD**2 / v) * diff  # (B, 3, 2)
        return (r[..., None] * post).sum(1).to(x.dtype)


@pytest.mark.parametrize("schedule", sorted(SCHEDULES))
@pytest.mark.parametrize("sampler,steps,eta", [("ddpm", 200, 0.0), ("ddim", 50, 0.0), ("ddim", 100, 1.0)])
def test_samplers_exact_denoiser_reproduce_mixture(schedule, sampler, steps, eta):
    diffusion = GaussianDiffusion(schedule=schedule, num_train_timesteps=1000)
    x = diffusion.sample(ExactMixtureDenoiser(diffusion), (4000, 2), sampler=sampler, steps=steps, eta=eta,
                         generator=torch.Generator().manual_seed(11))
    weights, means, stds = mixture_stats(x)
    assert torch.allclose(weights, WEIGHTS, atol=0.03), weights
    assert torch.allclose(means, MEANS, atol=0.05), means
    assert torch.allclose(stds, torch.full((3,), STD), atol=0.04), stds


def test_untrained_model_fails_mixture_check():
    """The mixture check can fail: an untrained denoiser does not reproduce the weights and means."""
    torch.manual_seed(5)
    diffusion = GaussianDiffusion()
    x = diffusion.sample(TinyDenoiser(), (2000, 2), sampler="ddim", steps=20,
                         generator=torch.Generator().manual_seed(0))
    weights, means, _ = mixture_stats(x)
    assert not (torch.allclose(weights, WEIGHTS, atol=0.05) and torch.allclose(means, MEANS, atol=0.15))


def test_ddim_eta0_deterministic_given_noise():
    torch.manual_seed(0)
    diffusion = GaussianDiffusion(num_train_timesteps=1000)
    model = TinyDenoiser().eval()
    noise = torch.randn(64, 2)
    a = diffusion.sample(model, (64, 2), sampler="ddim", steps=10, noise=noise,
                         generator=torch.Generator().manual_seed(1))
    b = diffusion.sample(model, (64, 2), sampler="ddim", steps=10, noise=noise,
                         generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b)  # eta = 0: only the starting noise matters
    c = diffusion.sample(model, (64, 2), sampler="ddim", steps=10, generator=torch.Generator().manual_seed(1))
    d = diffusion.sample(model, (64, 2), sampler="ddim", steps=10, generator=torch.Generator().manual_seed(2))
    assert not torch.allclose(c, d)  # different seeds, different starting noise
    # eta > 0 with the same starting noise but different generators differs
    e = diffusion.sample(model, (64, 2), sampler="ddim", steps=10, eta=1.0, noise=noise,
                         generator=torch.Generator().manual_seed(1))
    f = diffusion.sample(model, (64, 2), sampler="ddim", steps=10, eta=1.0, noise=noise,
                         generator=torch.Generator().manual_seed(2))
    assert not torch.allclose(e, f)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_same_seed_same_samples(sampler):
    torch.manual_seed(0)
    diffusion = GaussianDiffusion(num_train_timesteps=200)
    model = TinyDenoiser().eval()
    kw = dict(sampler=sampler, steps=20, eta=0.5)
    a = diffusion.sample(model, (32, 2), generator=torch.Generator().manual_seed(7), **kw)
    b = diffusion.sample(model, (32, 2), generator=torch.Generator().manual_seed(7), **kw)
    c = diffusion.sample(model, (32, 2), generator=torch.Generator().manual_seed(8), **kw)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)


def _naive_ddpm(diffusion, model, noise, zs, steps):
    """Reference DDPM written from the per-step beta_t form (Ho et al. 2020, Eq. 6-7) in float64."""
    times = diffusion.sampling_times(steps).double()
    ab = diffusion.alpha_bar(times)
    x = noise.double()
    for i in range(steps):
        s_vec = torch.full((x.shape[0],), float(times[i]))
        x0 = model(x.float(), s_vec).double()
        if i == steps - 1:
            return x0
        a_t, a_p = ab[i].item(), ab[i + 1].item()
        beta = 1 - a_t / a_p
        mean = (math.sqrt(a_p) * beta / (1 - a_t)) * x0 + (math.sqrt(1 - beta) * (1 - a_p) / (1 - a_t)) * x
        x = mean + math.sqrt(beta * (1 - a_p) / (1 - a_t)) * zs[i].double()


def test_ddpm_matches_naive_reference():
    torch.manual_seed(0)
    model = TinyDenoiser().eval()
    for steps, n in ((3, 5), (8, 17)):
        diffusion = GaussianDiffusion(num_train_timesteps=64, schedule="sigmoid")
        g = torch.Generator().manual_seed(steps)
        noise = torch.randn(n, 2, generator=g)
        zs = [torch.randn(n, 2, generator=g) for _ in range(steps - 1)]
        gen = torch.Generator().manual_seed(steps)
        out = diffusion.sample(model, (n, 2), sampler="ddpm", steps=steps, generator=gen)
        ref = _naive_ddpm(diffusion, model, noise, zs, steps)
        assert torch.allclose(out.double(), ref, atol=1e-4)


def test_ddim_eta1_step_matches_ddpm_variance():
    """One DDIM step with eta = 1 has the same mean and std as the DDPM posterior step."""
    const = torch.tensor([0.7, -0.3])
    model = lambda x, s, cond=None, cond_mask=None: const.expand_as(x)  # noqa: E731
    noise = torch.zeros(20000, 2)
    diffusion = GaussianDiffusion(num_train_timesteps=10)
    outs = {sampler: _one_step(diffusion, model, noise, sampler) for sampler in ("ddpm", "ddim")}
    assert torch.allclose(outs["ddpm"].mean(0), outs["ddim"].mean(0), atol=0.02)
    assert torch.allclose(outs["ddpm"].std(0), outs["ddim"].std(0), atol=0.02)
    assert outs["ddim"].std(0).min() > 0.1  # the step really is stochastic


def _one_step(diffusion, model, noise, sampler):
    """State after the first of two steps, recovered by a model that records the x it is called with."""
    seen = []

    def recording(x, s, cond=None, cond_mask=None):
        seen.append(x.clone())
        return model(x, s)

    diffusion.sample(recording, tuple(noise.shape), sampler=sampler, steps=2, eta=1.0, noise=noise,
                     generator=torch.Generator().manual_seed(0))
    return seen[1]


def test_eps_objective_sampling_runs_and_clips():
    torch.manual_seed(0)
    diffusion = GaussianDiffusion(objective="eps", clip_x0=1.0)
    model = TinyDenoiser().eval()
    x = diffusion.sample(model, (16, 2), sampler="ddim", steps=10, generator=torch.Generator().manual_seed(0))
    assert x.abs().max() <= 1.0 + 1e-6


# ---------------------------------------------------------------------------- classifier-free guidance


def _cond_setup():
    torch.manual_seed(0)
    model = TinyDenoiser(cond_dim=3).eval()
    cond = torch.randn(16, 3)
    return GaussianDiffusion(num_train_timesteps=100), model, cond


def test_guidance_scale_zero_is_unconditional_sample():
    diffusion, model, cond = _cond_setup()
    kw = dict(sampler="ddpm", steps=10)
    guided0 = diffusion.sample(model, (16, 2), cond=cond, guidance_scale=0.0,
                               generator=torch.Generator().manual_seed(3), **kw)
    uncond = diffusion.sample(model, (16, 2), cond=None, generator=torch.Generator().manual_seed(3), **kw)
    assert torch.equal(guided0, uncond)
    other = diffusion.sample(model, (16, 2), cond=torch.randn(16, 3) * 5, guidance_scale=0.0,
                             generator=torch.Generator().manual_seed(3), **kw)
    assert torch.equal(guided0, other)
    conditional = diffusion.sample(model, (16, 2), cond=cond, guidance_scale=1.0,
                                   generator=torch.Generator().manual_seed(3), **kw)
    assert not torch.allclose(conditional, uncond)


def test_guided_prediction_formula():
    diffusion, model, cond = _cond_setup()
    x, s = torch.randn(16, 2), torch.rand(16)
    c = model(x, s, cond=cond)
    u = model(x, s, cond=cond, cond_mask=torch.ones(16, dtype=torch.bool))
    assert torch.equal(diffusion.guided_prediction(model, x, s, cond, 1.0), c)
    assert torch.equal(diffusion.guided_prediction(model, x, s, cond, 0.0), u)
    for scale in (0.5, 3.0):
        assert torch.allclose(diffusion.guided_prediction(model, x, s, cond, scale), u + scale * (c - u), atol=1e-5)
    # without a condition the scale is ignored
    assert torch.equal(diffusion.guided_prediction(model, x, s, None, 3.0), model(x, s))


def test_sample_argument_errors():
    diffusion, model, cond = _cond_setup()
    with pytest.raises(ValueError, match="sampler"):
        diffusion.sample(model, (16, 2), sampler="euler")
    with pytest.raises(ValueError, match="shape"):
        diffusion.sample(model, (16,))
    with pytest.raises(ValueError, match="cond"):
        diffusion.sample(model, (8, 2), cond=cond)
    with pytest.raises(ValueError, match="objective"):
        GaussianDiffusion(objective="v")
