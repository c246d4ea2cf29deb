"""Gaussian diffusion for SceneMI: the cosine schedule, the forward process and a DDIM-style sampler.

Written in the manner of diffusers' schedulers: small objects, each step numbered after the
equation it implements. Time steps are 0-indexed, ``t = 0 .. T-1``; the paper's (1-indexed)
step ``t`` is our ``t - 1``, so the paper's imputation range ``[T, T* + 1]`` is ``t >= T*`` here.

References:
  [DDPM] Ho et al. 2020, "Denoising Diffusion Probabilistic Models", eqs. 4, 6, 7.
  [IDDPM] Nichol & Dhariwal 2021, "Improved DDPM", eq. 17 (cosine schedule).
  [DDIM] Song et al. 2021, "Denoising Diffusion Implicit Models", eqs. 12, 16.
  [SceneMI] Hwang et al. 2025, Sec. 3.2 (the network predicts x0; T = 1000).

The network predicts ``x0`` (not the noise), so every step is written in terms of ``x0_hat``.
"""
from __future__ import annotations

import math

import torch

T_DEFAULT = 1000


def cosine_alphas_cumprod(T: int = T_DEFAULT, s: float = 0.008, max_beta: float = 0.999) -> torch.Tensor:
    """[IDDPM eq. 17] alpha_bar(t) = f(t) / f(0), f(t) = cos^2(((t/T + s) / (1 + s)) * pi / 2),
    discretised as betas_t = min(1 - alpha_bar(t+1)/alpha_bar(t), 0.999) and re-accumulated
    (the clipping changes the last step only), float64."""
    f = lambda u: math.cos((u / T + s) / (1 + s) * math.pi / 2) ** 2  # noqa: E731
    betas = torch.tensor([min(1 - f(i + 1) / f(i), max_beta) for i in range(T)], dtype=torch.float64)
    return torch.cumprod(1.0 - betas, 0)


class CosineSchedule:
    """The noise schedule and the closed forms of the forward process and its posterior."""

    def __init__(self, T: int = T_DEFAULT):
        if T < 1:
            raise ValueError(f"T must be >= 1, got {T}")
        self.T = T
        ab = cosine_alphas_cumprod(T)
        self.alphas_cumprod = ab                                          # alpha_bar_t
        self.alphas_cumprod_prev = torch.cat([ab.new_ones(1), ab[:-1]])   # alpha_bar_{t-1}, = 1 at t = 0
        self.betas = 1.0 - ab / self.alphas_cumprod_prev
        # [DDPM eq. 7] posterior q(x_{t-1} | x_t, x0) = N(mu~, beta~)
        self.posterior_variance = self.betas * (1.0 - self.alphas_cumprod_prev) / (1.0 - ab)
        self.posterior_coef_x0 = self.betas * self.alphas_cumprod_prev.sqrt() / (1.0 - ab)
        self.posterior_coef_xt = (1.0 - self.alphas_cumprod_prev) * (1.0 - self.betas).sqrt() / (1.0 - ab)

    @staticmethod
    def _at(a: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        """a[t] shaped to broadcast against ``like`` (batch first)."""
        v = a.to(like.device)[t.to(like.device).long()].to(like.dtype)
        return v.reshape(v.shape + (1,) * (like.dim() - v.dim()))

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """[DDPM eq. 4] x_t = sqrt(alpha_bar_t) x0 + sqrt(1 - alpha_bar_t) eps."""
        ab = self._at(self.alphas_cumprod, t, x0)
        return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise

    def posterior_mean_variance(self, x0: torch.Tensor, x_t: torch.Tensor, t: torch.Tensor):
        """[DDPM eqs. 6-7] mu~_t = c0 x0 + ct x_t and beta~_t of q(x_{t-1} | x_t, x0)."""
        mean = self._at(self.posterior_coef_x0, t, x_t) * x0 + self._at(self.posterior_coef_xt, t, x_t) * x_t
        return mean, self._at(self.posterior_variance, t, x_t)

    def eps_from_x0(self, x_t: torch.Tensor, t: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
        """eps = (x_t - sqrt(alpha_bar_t) x0) / sqrt(1 - alpha_bar_t) (eq. 4 solved for eps)."""
        ab = self._at(self.alphas_cumprod, t, x_t)
        return (x_t - ab.sqrt() * x0) / (1.0 - ab).sqrt()


def respaced_timesteps(T: int, steps: int) -> list[int]:
    """``steps`` time steps out of ``0..T-1``, descending, evenly spaced, always ending at 0 and
    starting at T-1 ("linspace" spacing); ``steps == T`` gives every step."""
    if not 1 <= steps <= T:
        raise ValueError(f"steps must be in [1, {T}], got {steps}")
    if steps == 1:
        return [T - 1]
    ts = torch.linspace(T - 1, 0, steps, dtype=torch.float64).round().long().tolist()
    out: list[int] = []
    for t in ts:               # rounding can not produce duplicates for steps <= T, keep it safe
        if not out or t < out[-1]:
            out.append(int(t))
    return out


class DDIMSampler:
    """DDIM-style sampler over a respaced subsequence of time steps [DDIM eq. 12 with eq. 16].

    For consecutive time steps ``t > s`` (``s = -1`` after the last, with alpha_bar = 1):

        1. eps_hat = (x_t - sqrt(ab_t) x0_hat) / sqrt(1 - ab_t)
        2. sigma   = eta * sqrt((1 - ab_s) / (1 - ab_t)) * sqrt(1 - ab_t / ab_s)       [eq. 16]
        3. x_s     = sqrt(ab_s) x0_hat + sqrt(1 - ab_s - sigma^2) eps_hat + sigma z    [eq. 12]

    ``eta = 0`` is deterministic DDIM. With every step (``steps == T``) and ``eta = 1`` sigma^2 is
    the DDPM posterior variance beta~_t and step 3 is the DDPM posterior mean, i.e. exactly the
    paper's 1000-step ancestral sampler; with fewer steps and ``eta = 1`` it is DDPM on the
    respaced schedule (improved-diffusion's "respacing").
    """

    def __init__(self, schedule: CosineSchedule, steps: int, eta: float = 0.0):
        if eta < 0:
            raise ValueError(f"eta must be >= 0, got {eta}")
        self.schedule = schedule
        self.eta = float(eta)
        self.timesteps = respaced_timesteps(schedule.T, steps)

    def __len__(self) -> int:
        return len(self.timesteps)

    def prev_timestep(self, i: int) -> int:
        return self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1

    def step(self, x0_hat: torch.Tensor, i: int, x_t: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """One step from ``timesteps[i]`` to the next (or to the final sample after the last)."""
        t = self.timesteps[i]
        s = self.prev_timestep(i)
        ab = self.schedule.alphas_cumprod
        ab_t = float(ab[t])
        ab_s = 1.0 if s < 0 else float(ab[s])
        if s < 0:
            return x0_hat                                             # x_{-1} := x0_hat
        eps = (x_t - math.sqrt(ab_t) * x0_hat) / math.sqrt(1.0 - ab_t)                        # 1.
        sigma = self.eta * math.sqrt((1.0 - ab_s) / (1.0 - ab_t)) * math.sqrt(1.0 - ab_t / ab_s)  # 2.
        out = math.sqrt(ab_s) * x0_hat + math.sqrt(max(1.0 - ab_s - sigma * sigma, 0.0)) * eps    # 3.
        if sigma > 0:
            if noise is None:
                raise ValueError("eta > 0 needs a noise tensor for each step")
            out = out + sigma * noise
        return out
