"""DiT flow-matching action expert (paper section 3.1 and appendix A).

Token sequence per sample: [state token ; T noisy-action tokens] of width `hidden_dim`. Every
block is adaLN-modulated by the flow timestep and does self-attention over that sequence, then
cross-attention to the conditioning, then an MLP:

- GR00T-style (`Conditioning.tokens` has one entry): every block cross-attends the same H_cond.
- pi-style (one entry per block): block i cross-attends H_cond^(i), built from the i-th of the last
  N MLLM layers (N = `num_layers`).
- AE-Fusion (`extra_cross_attn=True`): each block also cross-attends `Conditioning.extra` with its
  own attention, in parallel with the main one; the two outputs are summed before the gated
  residual.

Flow matching (tau = 0 is noise, tau = 1 is data): s ~ Beta(1.5, 1.0), A_tau = (1 - tau) eps +
tau A, with tau from s by `tau_sampling` (see `sample_tau`), the network predicts the velocity v = A - eps (MSE over real action steps). Sampling runs
Euler from noise at tau = 0 to tau = 1 over `num_inference_steps` equal steps; the noise is the
training prior N(0, I) scaled by `noise_scale` (see the config).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mix3d_core.dataclass_dict import DictConfig, require_at_least
from mix3d_core.models.conditioning import Conditioning


TAU_SAMPLINGS = ("groot", "literal")


@dataclass(frozen=True)
class ActionExpertConfig(DictConfig):
    action_dim: int = 7
    state_dim: int = 8
    horizon: int = 16
    hidden_dim: int = 128
    num_layers: int = 4
    num_heads: int = 4
    cond_dim: int = 128
    mlp_ratio: float = 4.0
    extra_cross_attn: bool = False
    num_inference_steps: int = 4
    tau_alpha: float = 1.5
    tau_beta: float = 1.0
    tau_sampling: str = "groot"  # "groot": tau = (0.999 - s) / 0.999; "literal": tau = 0.999 s
    # Sampling only: the standard deviation of the noise the Euler integration starts from. 1 is
    # the prior the expert was trained on; below 1 starts nearer the prior's mean, which lowers the
    # chunk's sampling variance (0 gives one deterministic chunk per observation). The paper is
    # silent (it samples at 1). The default 1.0 keeps checkpoints saved before the field as they
    # were; a checkpoint's value is tuned on validation seeds after training
    # (`mix3d set-sampling`; the shipped pair's in checkpoints/README.md).
    noise_scale: float = 1.0
    # Execution only: how many actions of each chunk an open-loop rollout executes before it
    # re-plans (k of T; `mix3d_core.eval.chunking`). It is tuned on validation seeds with the two
    # settings above and saved with them (`mix3d set-sampling --execute-steps`), so the checkpoint
    # replans the way it was measured on every path that loads it; an explicit --execute-steps
    # still wins. The paper is silent. None (the default, and every checkpoint saved before the
    # field) keeps the executor's own default, k = T // 2.
    execute_steps: int | None = None
    # Compute the cross-attentions without projecting the context to keys and values: the queries
    # go through W_k instead, and W_v comes after the attention-weighted sum (`Attention`). The
    # same function, rounded differently. With 1 + horizon = 17 queries against hundreds of
    # context tokens (the tiny gated policy: 633) it needs about half the multiply-adds and none
    # of the [B, L, 2D] key/value tensors, whose strided backward copies were a large share of a
    # cached training step (`benchmarks/bench_fold_attention.py`). The paper is silent (an
    # implementation detail). Off by default so checkpoints saved before the field compute
    # exactly what they did.
    fold_cross_attention: bool = False

    def __post_init__(self) -> None:
        require_at_least(self, ("action_dim", "state_dim", "horizon", "hidden_dim", "num_layers", "num_heads",
                                "cond_dim", "num_inference_steps"))
        if self.hidden_dim % self.num_heads:
            raise ValueError(
                f"ActionExpertConfig.hidden_dim ({self.hidden_dim}) must be divisible by "
                f"num_heads ({self.num_heads})"
            )
        if self.mlp_ratio <= 0 or self.tau_alpha <= 0 or self.tau_beta <= 0:
            raise ValueError("ActionExpertConfig.mlp_ratio, tau_alpha and tau_beta must be > 0")
        if not (0.0 <= self.noise_scale <= 10.0):
            raise ValueError(f"ActionExpertConfig.noise_scale must be in [0, 10] (1 = the training prior), "
                             f"got {self.noise_scale}")
        if self.execute_steps is not None and not (1 <= self.execute_steps <= self.horizon):
            raise ValueError(f"ActionExpertConfig.execute_steps must be in [1, horizon={self.horizon}] or None "
                             f"(= horizon // 2), got {self.execute_steps}")
        if self.tau_sampling not in TAU_SAMPLINGS:
            raise ValueError(f"ActionExpertConfig.tau_sampling must be one of {TAU_SAMPLINGS}, "
                             f"got {self.tau_sampling!r}")

    def sampling(self, num_steps: int | None = None, noise_scale: float | None = None) -> tuple[int, float]:
        """(Euler steps, noise scale) a sample runs with: each override, else this config's."""
        steps = num_steps or self.num_inference_steps
        if steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {steps}")
        scale = self.noise_scale if noise_scale is None else float(noise_scale)
        if scale < 0:
            raise ValueError(f"noise_scale must be >= 0, got {scale}")
        return int(steps), scale

    @classmethod
    def tiny(cls, **kw: Any) -> "ActionExpertConfig":
        return cls(**{"hidden_dim": 128, "num_layers": 4, "num_heads": 4, "cond_dim": 128, **kw})

    @classmethod
    def full(cls, **kw: Any) -> "ActionExpertConfig":
        """GR00T-N1-like DiT: 16 layers, 32 heads x 48 = 1536 wide, conditioned on Qwen3-VL-4B
        (hidden 2560). For pi-style pass num_layers = the number of selected MLLM layers."""
        return cls(**{"hidden_dim": 1536, "num_layers": 16, "num_heads": 32, "cond_dim": 2560, **kw})


def timestep_embedding(tau: Tensor, dim: int, scale: float = 1000.0) -> Tensor:
    """Sinusoidal embedding of tau in [0, 1] (scaled so the frequencies resolve small steps)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=tau.device) / half)  # [h]
    ang = scale * tau.float()[:, None] * freqs[None]  # [B, h]
    emb = torch.cat([ang.cos(), ang.sin()], dim=-1)  # [B, 2h]
    return F.pad(emb, (0, dim - 2 * half))  # [B, dim]


class Attention(nn.Module):
    """Multi-head attention with separate query / context widths (self- or cross-attention).

    ``fold=True`` computes the same function without keys and values for the context: per head,
    q k_l = (q W_k) c_l + q b_k, and q b_k is the same for every l, so softmax drops it; and
    sum_l p_l (W_v c_l + b_v) = W_v (sum_l p_l c_l) + b_v because the weights p sum to 1. The cost
    is then linear in heads x queries instead of in the model width, which pays when the
    queries are few and the context long.
    """

    def __init__(self, dim: int, ctx_dim: int, heads: int, fold: bool = False) -> None:
        super().__init__()
        self.heads, self.fold = heads, fold
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(ctx_dim, 2 * dim)
        self.o = nn.Linear(dim, dim)

    def _folded(self, x: Tensor, ctx: Tensor, ctx_mask: Tensor | None) -> Tensor:
        b, n, d = x.shape
        h, c = self.heads, ctx.shape[-1]
        w_k, w_v = self.kv.weight.view(2, h, d // h, c).unbind(0)  # [h, d/h, C] each
        b_v = self.kv.bias.view(2, h, 1, d // h)[1]  # [h, 1, d/h]; b_k cancels in the softmax
        q = self.q(x).view(b, n, h, d // h).transpose(1, 2)  # [B, h, n, d/h]
        qk = torch.einsum("bhne,hec->bhnc", q, w_k).reshape(b, h * n, c)  # [B, h*n, C]
        s = torch.bmm(qk, ctx.transpose(1, 2)) * (d // h) ** -0.5  # [B, h*n, L]
        if ctx_mask is not None:
            s = s.masked_fill(~ctx_mask[:, None, :], float("-inf"))
        pc = torch.bmm(s.softmax(-1), ctx).view(b, h, n, c)  # [B, h, n, C]
        y = torch.einsum("bhnc,hec->bhne", pc, w_v) + b_v  # [B, h, n, d/h]
        return self.o(y.transpose(1, 2).reshape(b, n, d))  # [B, n, D]

    def forward(self, x: Tensor, ctx: Tensor, ctx_mask: Tensor | None = None) -> Tensor:
        if self.fold:
            return self._folded(x, ctx.to(x.dtype), ctx_mask)
        b, n, d = x.shape
        h = self.heads
        q = self.q(x).view(b, n, h, d // h).transpose(1, 2)  # [B, h, n, d/h]
        k, v = self.kv(ctx.to(x.dtype)).view(b, ctx.shape[1], 2, h, d // h).permute(2, 0, 3, 1, 4)
        mask = None if ctx_mask is None else ctx_mask[:, None, None, :]  # [B, 1, 1, L]
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # [B, h, n, d/h]
        return self.o(y.transpose(1, 2).reshape(b, n, d))  # [B, n, D]


class DiTBlock(nn.Module):
    def __init__(self, cfg: ActionExpertConfig) -> None:
        super().__init__()
        d = cfg.hidden_dim
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False)
        self.norm3 = nn.LayerNorm(d, elementwise_affine=False)
        self.self_attn = Attention(d, d, cfg.num_heads)
        fold = cfg.fold_cross_attention
        self.cross_attn = Attention(d, cfg.cond_dim, cfg.num_heads, fold)
        self.extra_attn = Attention(d, cfg.cond_dim, cfg.num_heads, fold) if cfg.extra_cross_attn else None
        hid = int(d * cfg.mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(d, hid), nn.GELU(approximate="tanh"), nn.Linear(hid, d))
        # adaLN: shift / scale / gate for the three sub-layers. Weights start at zero and gates at
        # one, so the untrained block is a plain pre-norm transformer block: gradients reach the
        # conditioning (and the fusion modules) from the first step, unlike adaLN-Zero.
        self.ada = nn.Linear(d, 9 * d)
        nn.init.zeros_(self.ada.weight)
        with torch.no_grad():
            self.ada.bias.zero_()
            self.ada.bias.view(9, d)[[2, 5, 8]] = 1.0

    def forward(self, x: Tensor, temb: Tensor, ctx: Tensor, ctx_mask: Tensor,
                extra: Tensor | None, extra_mask: Tensor | None) -> Tensor:
        m = self.ada(F.silu(temb)).unsqueeze(1).chunk(9, dim=-1)  # 9 x [B, 1, D]
        h = self.norm1(x) * (1 + m[1]) + m[0]
        x = x + m[2] * self.self_attn(h, h)  # [B, 1+T, D]
        h = self.norm2(x) * (1 + m[4]) + m[3]
        y = self.cross_attn(h, ctx, ctx_mask)  # [B, 1+T, D]
        if self.extra_attn is not None:
            if extra is None:
                raise ValueError("action expert has extra_cross_attn but the conditioning has no extra")
            y = y + self.extra_attn(h, extra, extra_mask)
        x = x + m[5] * y
        h = self.norm3(x) * (1 + m[7]) + m[6]
        return x + m[8] * self.mlp(h)  # [B, 1+T, D]


class ActionExpert(nn.Module):
    def __init__(self, cfg: ActionExpertConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.hidden_dim
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.state_enc = nn.Sequential(nn.Linear(cfg.state_dim, d), nn.SiLU(), nn.Linear(d, d))
        self.action_enc = nn.Sequential(nn.Linear(cfg.action_dim, d), nn.SiLU(), nn.Linear(d, d))
        self.pos = nn.Parameter(torch.randn(1, 1 + cfg.horizon, d) * 0.02)
        self.blocks = nn.ModuleList(DiTBlock(cfg) for _ in range(cfg.num_layers))
        self.norm_out = nn.LayerNorm(d, elementwise_affine=False)
        self.ada_out = nn.Linear(d, 2 * d)
        nn.init.zeros_(self.ada_out.weight)
        nn.init.zeros_(self.ada_out.bias)
        self.head = nn.Linear(d, cfg.action_dim)

    def contexts(self, cond: Conditioning) -> list[tuple[Tensor, Tensor]]:
        n = len(cond.tokens)
        if n == 1:
            return [(cond.tokens[0], cond.mask[0])] * self.cfg.num_layers
        if n != self.cfg.num_layers:
            raise ValueError(
                f"pi-style conditioning has {n} layers but the action expert has "
                f"{self.cfg.num_layers} blocks (need 1 or {self.cfg.num_layers})"
            )
        return list(zip(cond.tokens, cond.mask))

    def forward(self, x_tau: Tensor, tau: Tensor, state: Tensor, cond: Conditioning) -> Tensor:
        """Velocity prediction: x_tau [B, T, d_a], tau [B], state [B, d_s] (normalised) -> [B, T, d_a]."""
        if x_tau.shape[1:] != (self.cfg.horizon, self.cfg.action_dim):
            raise ValueError(
                f"noisy actions must be [B, {self.cfg.horizon}, {self.cfg.action_dim}], got {tuple(x_tau.shape)}"
            )
        if state.shape[-1] != self.cfg.state_dim:
            raise ValueError(f"state must be [B, {self.cfg.state_dim}], got {tuple(state.shape)}")
        temb = self.time_mlp(timestep_embedding(tau, self.cfg.hidden_dim).to(x_tau.dtype))  # [B, D]
        tokens = torch.cat([self.state_enc(state).unsqueeze(1), self.action_enc(x_tau)], dim=1)  # [B, 1+T, D]
        x = tokens + self.pos
        for block, (ctx, mask) in zip(self.blocks, self.contexts(cond)):
            x = block(x, temb, ctx, mask, cond.extra, cond.extra_mask)
        shift, scale = self.ada_out(F.silu(temb)).unsqueeze(1).chunk(2, dim=-1)  # [B, 1, D] each
        x = self.norm_out(x) * (1 + scale) + shift
        return self.head(x[:, 1:])  # [B, T, d_a]

    def sample_tau(self, n: int, device: torch.device) -> Tensor:
        """s ~ Beta(alpha, beta) (paper: Beta(1.5, 1.0)) mapped to tau in [0, 0.999].

        The paper writes "tau ~ Beta(1.5, 1)" next to A_tau = (1 - tau) eps + tau A and calls it the
        GR00T convention. GR00T's released code, with the same interpolation, draws
        tau = (0.999 - s) / 0.999, which puts the mass on the noisy end (as pi0 does); read
        literally, the text would put it on the clean end. We default to the code ("groot"): in
        our tiny-policy runs it converged about 2x faster; "literal" keeps the other reading.
        Either way tau stays below 1: at tau = 1 the input is exactly A and carries nothing about
        eps, so the target A - eps would be unpredictable there.
        """
        dist = torch.distributions.Beta(
            torch.tensor(self.cfg.tau_alpha, device=device), torch.tensor(self.cfg.tau_beta, device=device)
        )
        s = dist.sample((n,))  # [B]
        if self.cfg.tau_sampling == "groot":
            return (0.999 - s).clamp_min(0.0) / 0.999  # [B]
        return s * 0.999  # [B]

    def loss(self, actions: Tensor, state: Tensor, cond: Conditioning, action_mask: Tensor | None = None,
             noise: Tensor | None = None, tau: Tensor | None = None) -> Tensor:
        """Flow-matching MSE on (normalised) actions [B, T, d_a]; padded steps (mask False) excluded."""
        b = actions.shape[0]
        eps = torch.randn_like(actions) if noise is None else noise
        tau = self.sample_tau(b, actions.device) if tau is None else tau  # [B]
        t = tau.to(actions.dtype)[:, None, None]
        x_tau = (1 - t) * eps + t * actions  # [B, T, d_a]
        err = (self(x_tau, tau, state, cond) - (actions - eps)).pow(2)  # [B, T, d_a]
        if action_mask is None:
            return err.mean()
        w = action_mask.to(err.dtype).unsqueeze(-1)  # [B, T, 1]
        denom = (w.sum() * err.shape[-1]).clamp_min(1.0)
        return (err * w).sum() / denom

    @torch.no_grad()
    def sample(self, state: Tensor, cond: Conditioning, noise: Tensor, num_steps: int | None = None,
               noise_scale: float | None = None) -> Tensor:
        """Euler integration from `noise` [B, T, d_a] (a N(0, I) draw, scaled here by `noise_scale`,
        default the config's) at tau = 0 to actions at tau = 1; cond is reused every step."""
        steps, scale = self.cfg.sampling(num_steps, noise_scale)
        x = noise * scale  # [B, T, d_a]
        dt = 1.0 / steps
        for k in range(steps):
            tau = torch.full((x.shape[0],), k * dt, device=x.device, dtype=x.dtype)  # [B]
            x = x + dt * self(x, tau, state, cond)  # [B, T, d_a]
        return x
