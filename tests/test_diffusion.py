"""Diffusion: cosine schedule, forward process, posterior, and the DDIM / ancestral sampler."""
import math

import pytest
import torch

from scenemi.model.diffusion import CosineSchedule, DDIMSampler, cosine_alphas_cumprod, respaced_timesteps


@pytest.fixture(scope="module")
def sch():
    return CosineSchedule(1000)


def test_cosine_schedule(sch):
    ab = sch.alphas_cumprod
    assert ab.shape == (1000,) and ab.dtype == torch.float64
    assert (ab[1:] < ab[:-1]).all() and 0.999 < ab[0] < 1 and ab[-1] < 1e-4
    f = lambda t: math.cos((t / 1000 + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    for t in (0, 10, 500, 900):
        assert abs(float(ab[t]) - f(t + 1) / f(0)) < 1e-9          # unclipped steps follow f exactly
    assert float(sch.betas.max()) <= 0.999 + 1e-12
    torch.testing.assert_close(torch.cumprod(1 - sch.betas, 0), ab)
    assert cosine_alphas_cumprod(10).shape == (10,)


def test_q_sample_and_eps(sch):
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(4, 7, 3, generator=g)
    eps = torch.randn(4, 7, 3, generator=g)
    t = torch.tensor([0, 10, 500, 999])
    xt = sch.q_sample(x0, t, eps)
    ab = sch.alphas_cumprod[t].float()[:, None, None]
    torch.testing.assert_close(xt, ab.sqrt() * x0 + (1 - ab).sqrt() * eps)
    torch.testing.assert_close(sch.eps_from_x0(xt, t, x0), eps, rtol=1e-4, atol=1e-4)
    # statistics of x_t | x0 at one step
    x = sch.q_sample(torch.full((200_000,), 2.0), torch.full((200_000,), 300), torch.randn(200_000, generator=g))
    a = float(sch.alphas_cumprod[300])
    assert abs(float(x.mean()) - 2 * math.sqrt(a)) < 0.01 and abs(float(x.var()) - (1 - a)) < 0.01


def test_posterior_is_the_gaussian_product(sch):
    """q(x_{t-1} | x_t, x0) from Bayes: precision 1/(1-ab_{t-1}) + a_t/b_t (DDPM eqs. 6-7)."""
    x0 = torch.randn(3, 5, dtype=torch.float64)
    xt = torch.randn(3, 5, dtype=torch.float64)
    for t in (1, 50, 999):
        tt = torch.full((3,), t)
        mean, var = sch.posterior_mean_variance(x0, xt, tt)
        ab_prev, beta = float(sch.alphas_cumprod_prev[t]), float(sch.betas[t])
        prec = 1 / (1 - ab_prev) + (1 - beta) / beta
        m = (math.sqrt(ab_prev) * x0 / (1 - ab_prev) + math.sqrt(1 - beta) * xt / beta) / prec
        torch.testing.assert_close(mean, m)
        torch.testing.assert_close(var.expand_as(mean), torch.full_like(mean, 1 / prec))


def test_respacing():
    assert respaced_timesteps(1000, 1000) == list(range(999, -1, -1))
    for n in (1, 2, 10, 50, 100, 333):
        ts = respaced_timesteps(1000, n)
        assert len(ts) == n and ts[0] == 999 and (n == 1 or ts[-1] == 0)
        assert all(a > b for a, b in zip(ts, ts[1:]))
    for bad in (0, 1001):
        with pytest.raises(ValueError):
            respaced_timesteps(1000, bad)
    with pytest.raises(ValueError):
        DDIMSampler(CosineSchedule(10), 5, eta=-1)


def test_ddim_eta1_full_is_ddpm_ancestral(sch):
    """With every step and eta = 1 the DDIM update is x_{t-1} = mu~ + sqrt(beta~) z."""
    s = DDIMSampler(sch, 1000, eta=1.0)
    g = torch.Generator().manual_seed(1)
    for i in (0, 1, 500, 990, 998):
        t = s.timesteps[i]
        x0, xt, z = (torch.randn(2, 6, generator=g, dtype=torch.float64) for _ in range(3))
        mean, var = sch.posterior_mean_variance(x0, xt, torch.full((2,), t))
        torch.testing.assert_close(s.step(x0, i, xt, z), mean + var.sqrt() * z)
    x0 = torch.randn(2, 6, dtype=torch.float64)
    torch.testing.assert_close(s.step(x0, 999, torch.randn(2, 6, dtype=torch.float64)), x0)   # t = 0 -> x0
    with pytest.raises(ValueError):
        s.step(x0, 5, x0)                                             # eta > 0 needs noise


@pytest.mark.parametrize("steps", [1000, 50, 7])
def test_ddim_eta0_with_a_perfect_denoiser_returns_x0(sch, steps):
    s = DDIMSampler(sch, steps, eta=0.0)
    g = torch.Generator().manual_seed(2)
    target = torch.randn(3, 4, generator=g, dtype=torch.float64)
    x = torch.randn(3, 4, generator=g, dtype=torch.float64)
    for i, t in enumerate(s.timesteps):
        x = s.step(target, i, x)
    torch.testing.assert_close(x, target)
    # and a deterministic DDIM trajectory stays on q(x_t | x0) for that eps
    s = DDIMSampler(sch, steps, eta=0.0)
    eps = torch.randn(3, 4, generator=g, dtype=torch.float64)
    x = sch.q_sample(target, torch.full((3,), s.timesteps[0]), eps)
    x1 = s.step(target, 0, x)
    t1 = s.prev_timestep(0)
    if t1 >= 0:
        torch.testing.assert_close(x1, sch.q_sample(target, torch.full((3,), t1), eps))
