"""The MarineFormer network (paper Alg. 1) and its baselines, built from one config.

Pipeline per time step (paper §III-D, Alg. 1):

1. **Graph nodes.** ego, cf (flow grid), so (sonar beams), ao (tracked obstacles,
   each augmented with its row of the alignment matrix A = softmax(B D Dᵀ Bᵀ)).
2. **Spatial attention.** Q_cf from the ego node; K_cf, V_cf from a small CNN over
   tanh(flow grid); Q_ao and Q_so from ε_cf; masked scaled dot-product attention
   (eq. 5) over the flow cells, the sonar beams and the tracked obstacles.
   h₀ = [ε_cf, ε_ao, ε_so].
3. **Temporal attention.** A causal transformer (pre-LN, 1 layer, 1 head by
   default) over each episode's own last τ values of h₀; its memory is cleared at
   every episode start.
4. The output feeds the actor (Gaussian mean + state-independent log-std) and the
   critic; PPO shares this one backbone between them.

Two forward modes compute the same function (tested to agree numerically):

* :meth:`Backbone.step` — streaming, for acting: per-env ring buffers (a KV cache) of
  the last τ steps (GRU: the hidden state), cleared where ``starts`` is set.
* :meth:`Backbone.sequence` — for training: a rollout chunk (T, E) at once, the
  spatial encoder batched over all T·E steps and a banded causal attention mask of
  width τ that also stops at episode starts.

Variants (``NetworkConfig.arch`` and flags): ``marineformer``; ``gru`` (the PPO+GRU
row of Table I: the spatial part with a GRU in place of the transformer); ``mlp``
(flattened observation MLP without memory, a simple baseline and the policy for
plain Box observations); ``no_flow`` (no cf node: the ao/so queries come from an
ego embedding); ``no_align`` (ao nodes without their alignment rows).

Input normalisation (fixed, inside the net, so checkpoints are self-contained):
world positions / ``arena_half`` (20 m), speeds / ``max_steer_speed`` (2 m/s), sonar
ranges and tracked relative positions / the sensor range (5 m), flow through tanh
(paper). The ego node is lifted to 14 features: the 9 raw ones plus the goal and the
velocity in the USV frame and the goal distance, because the policy acts in the USV
frame and the raw world-frame vector makes that rotation hard to learn. Optionally a
running mean/std (``norm_obs``) standardises the ego features further; its state is
stored in buffers and updated only between PPO updates (see
:meth:`Backbone.update_normalizer`), so rollout and training see the same function.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple, cast

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.spaces import EGO_DIM, obs_shapes

__all__ = [
    "NetworkConfig",
    "MemoryState",
    "Obs",
    "Backbone",
    "ActorCritic",
    "BinnedActionHead",
    "RunningNorm",
    "build_actor_critic",
    "masked_attention",
]

Obs = Tensor | dict[str, Tensor]
"""One batch of observations: a tensor (Box spaces) or a dict in :mod:`marineformer.spaces` layout."""

ARCHS = ("marineformer", "gru", "mlp")
EGO_FEATURES = EGO_DIM + 5  # raw ego + goal (x, y) and velocity (x, y) in the USV frame + goal distance
_NEG = -1e9  # finite "minus infinity": a fully masked row stays finite (its weights are then zeroed)


@dataclass(frozen=True)
class NetworkConfig:
    """Architecture of the policy/value network (one frozen dataclass for all variants).

    Widths default to what trains fast on a 2-core CPU: d = 64 for queries, attention
    outputs and the transformer (d_ff 128), 32 for the per-node hidden layers and the
    flow CNN. Parameter counts (actor-critic, default obs layout): marineformer
    76,540; gru 67,892; mlp 99,461; no_flow 70,012; no_align 75,565. The authors'
    code uses 256–512, about 16x the FLOPs per step.

    ``node_heads`` / ``node_layers`` / ``head_hidden`` (defaults 1 / 1 / 0: the network above)
    give the node attention several heads (each attends with its slice of Q, K and V, so one
    pooled message can carry several beams or obstacles), the sonar and obstacle nodes deeper
    per-node encoders, and the actor an MLP head. 4 / 2 / 128: 87,100 parameters.
    """

    arch: str = "marineformer"  # "marineformer" | "gru" | "mlp"
    no_flow: bool = False  # ablation: drop the cf node, queries from the ego embedding
    no_align: bool = False  # ablation: ao nodes without their alignment-matrix rows
    d_model: int = 64  # width of the queries, attention outputs, h0 parts and the temporal core
    node_hidden: int = 32  # width of the per-node hidden layer under K/V (sonar beams, obstacles)
    cnn_channels: tuple[int, int] = (32, 32)  # flow CNN: 3x3 stride-2 conv, then 1x1 conv (channels)
    tau: int = 8  # temporal window: the transformer attends over the last tau steps
    n_layers: int = 1  # transformer layers
    n_heads: int = 1  # transformer heads
    d_ff: int = 128  # transformer feed-forward width
    mlp_hidden: tuple[int, ...] = (128, 128)  # hidden widths of the "mlp" arch
    norm_obs: bool = True  # running mean/std of the ego features (or the Box vector)
    log_std_init: float = -0.5  # initial log std of the pre-scaling Gaussian (std 0.61 of the limit)
    node_heads: int = 1  # heads of the cf / so / ao node attention (each d_model / node_heads wide)
    node_layers: int = 1  # hidden layers of the per-beam (so) and per-obstacle (ao) encoders
    head_hidden: int = 0  # width of a hidden layer in the actor head (0: a linear head)
    # actor head over this many bins per action dimension (centres -1 .. 1), trained by
    # cross-entropy and decoded at the most likely bin (see BinnedActionHead); 0: the Gaussian
    # mean head. For distilled students only (PPO needs the Gaussian)
    action_bins: int = 0

    def validate(self) -> NetworkConfig:
        if self.arch not in ARCHS:
            raise ConfigError(f"network.arch={self.arch!r} is invalid: allowed {ARCHS}")
        if not 4 <= self.d_model <= 1024:
            raise ConfigError(f"network.d_model={self.d_model} is invalid: allowed 4..1024")
        if not 1 <= self.node_hidden <= 1024:
            raise ConfigError(f"network.node_hidden={self.node_hidden} is invalid: allowed 1..1024")
        if not 1 <= self.tau <= 512:
            raise ConfigError(f"network.tau={self.tau} is invalid: allowed 1..512")
        if not 1 <= self.n_layers <= 8:
            raise ConfigError(f"network.n_layers={self.n_layers} is invalid: allowed 1..8")
        if self.n_heads < 1 or self.d_model % self.n_heads:
            raise ConfigError(
                f"network.n_heads={self.n_heads} is invalid: must be >= 1 and divide d_model={self.d_model}"
            )
        if self.node_heads < 1 or self.d_model % self.node_heads:
            raise ConfigError(
                f"network.node_heads={self.node_heads} is invalid: must be >= 1 and divide d_model={self.d_model}"
            )
        if not 1 <= self.node_layers <= 4:
            raise ConfigError(f"network.node_layers={self.node_layers} is invalid: allowed 1..4")
        if not 0 <= self.head_hidden <= 1024:
            raise ConfigError(
                f"network.head_hidden={self.head_hidden} is invalid: allowed 0..1024 (0: linear)"
            )
        if self.action_bins != 0 and not 3 <= self.action_bins <= 255:
            raise ConfigError(
                f"network.action_bins={self.action_bins} is invalid: allowed 0 (Gaussian head) or 3..255"
            )
        if len(self.cnn_channels) != 2 or min(self.cnn_channels) < 1:
            raise ConfigError(f"network.cnn_channels={self.cnn_channels} is invalid: two positive ints")
        if not self.mlp_hidden or min(self.mlp_hidden) < 1:
            raise ConfigError(f"network.mlp_hidden={self.mlp_hidden} is invalid: positive ints")
        if self.d_ff < 1:
            raise ConfigError(f"network.d_ff={self.d_ff} is invalid: allowed >= 1")
        if not math.isfinite(self.log_std_init):
            raise ConfigError(f"network.log_std_init={self.log_std_init} is invalid: a finite number")
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> NetworkConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ConfigError."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"unknown network config keys {sorted(unknown)}: allowed {sorted(known)}")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        return cls(**values).validate()


NODE_OPTIONS = ("node_heads", "node_layers", "head_hidden", "d_model", "node_hidden", "tau", "d_ff")


def add_node_options(parser: Any) -> None:
    """``--node-heads / --node-layers / --head-hidden / --d-model / --node-hidden / --tau / --d-ff`` for a CLI that builds a new network."""
    nc = NetworkConfig()
    for name, what in zip(
        NODE_OPTIONS,
        (
            "node attention heads",
            "per-node encoder layers",
            "actor head hidden width, 0: linear",
            "width of the queries, node messages and the transformer",
            "width of the per-beam and per-obstacle hidden layers",
            "the transformer's window of past steps",
            "the transformer's feed-forward width",
        ),
        strict=True,
    ):
        flag = "--" + name.replace("_", "-")
        parser.add_argument(flag, type=int, default=None, help=f"{what} (default {getattr(nc, name)})")


def node_options(args: Any) -> dict[str, Any]:
    """The node options given on the command line (for ``NetworkConfig(**...)``)."""
    return {k: getattr(args, k) for k in NODE_OPTIONS if getattr(args, k) is not None}


class MemoryState(NamedTuple):
    """Streaming memory of a batch of E envs (fields unused by a core are empty).

    tokens: (L, E, tau, 2d) keys|values of each transformer layer for the last tau steps, newest
            last (a KV cache: recomputed from raw observations after a weight update).
    valid:  (E, tau) bool, slot holds a step of the env's current episode.
    hidden: (E, d) GRU hidden state.
    """

    tokens: Tensor
    valid: Tensor
    hidden: Tensor

    def select(self, idx: Tensor) -> MemoryState:
        """The memory of the envs ``idx`` (an index tensor)."""
        return MemoryState(self.tokens[:, idx], self.valid[idx], self.hidden[idx])


# --------------------------------------------------------------------------- helpers


def _mlp(sizes: list[int], act: type[nn.Module] = nn.ReLU, last_act: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or last_act:
            layers.append(act())
    return nn.Sequential(*layers)


def masked_attention(q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None = None) -> Tensor:
    """Single-query scaled dot-product attention (paper eq. 5).

    q (B, d), k and v (B, N, d), mask (B, N) bool (True = attend). Masked keys get zero
    weight; a row with no valid key returns exactly zero (finite, no NaN).
    """
    scores = (k * q[:, None, :]).sum(-1) * (1.0 / math.sqrt(q.shape[-1]))
    if mask is None:
        w = torch.softmax(scores, dim=-1)
    else:
        w = torch.softmax(scores.masked_fill(~mask, _NEG), dim=-1) * mask
    return (w[..., None] * v).sum(1)


class KVAttention(nn.Module):
    """Attention whose keys and values are linear heads on a shared per-node hidden φ.

    K = W_k φ + b_k and V = W_v φ + b_v (the last layers of Φ_K and Φ_V). The product
    is evaluated in the hidden space without materialising K and V:
    q·K_n = (W_kᵀ q)·φ_n + q·b_k, where the last term is the same for every key and
    cancels in the softmax, and Σ_n w_n V_n = W_v (Σ_n w_n φ_n) + b_v Σ_n w_n. Exactly
    eq. 5, at O(h) instead of O(h·2d) per key: the 30 obstacle slots, 11 beams and 16
    flow cells per step then cost little more than their first layer.
    """

    def __init__(self, hidden: int, d: int, heads: int = 1) -> None:
        super().__init__()
        self.key = nn.Linear(hidden, d)
        self.value = nn.Linear(hidden, d)
        self.heads = heads
        self.scale = 1.0 / math.sqrt(d // heads)

    def forward(self, q: Tensor, phi: Tensor, mask: Tensor | None = None) -> Tensor:
        """q (B, d), φ (B, N, h), mask (B, N) bool -> (B, d); a row with no valid key gives 0."""
        if self.heads > 1:
            return self._multi_head(q, phi, mask)
        # bmm rather than einsum (which picks a slower path for these shapes on CPU)
        scores = torch.bmm(phi, (q @ self.key.weight)[:, :, None]).squeeze(-1) * self.scale
        if mask is None:
            w = torch.softmax(scores, -1)
            return self.value(torch.bmm(w[:, None, :], phi).squeeze(1))
        w = torch.softmax(scores.masked_fill(~mask, _NEG), -1) * mask
        z = torch.bmm(w[:, None, :], phi).squeeze(1)
        return z @ self.value.weight.T + w.sum(-1, keepdim=True) * self.value.bias

    def _multi_head(self, q: Tensor, phi: Tensor, mask: Tensor | None) -> Tensor:
        """The same with ``heads`` heads: head j attends with its slice of q, K and V.

        Also in the hidden space: head j's scores are φ·(W_k,jᵀ q_j) and its message
        W_v,j (Σ_n w_jn φ_n) + b_v,j Σ_n w_jn, so K and V (B, N, d) are never formed
        (about 2x faster per training step with 4 heads than materialising them, `bench/distill.py`).
        """
        bsz, _, hid = phi.shape
        heads = self.heads
        dh = q.shape[-1] // heads
        u = torch.einsum("bhd,hdk->bhk", q.view(bsz, heads, dh), self.key.weight.view(heads, dh, hid))
        scores = torch.bmm(phi, u.transpose(1, 2)) * self.scale  # (B, N, heads)
        if mask is None:
            w = torch.softmax(scores, 1)
        else:
            w = torch.softmax(scores.masked_fill(~mask[..., None], _NEG), 1) * mask[..., None]
        z = torch.bmm(w.transpose(1, 2), phi)  # (B, heads, hidden)
        msg = torch.einsum("bhk,hdk->bhd", z, self.value.weight.view(heads, dh, hid))
        return (msg + w.sum(1)[..., None] * self.value.bias.view(heads, dh)).reshape(bsz, -1)

    def shared_keys(
        self, q: Tensor, phi_shared: Tensor, rows: tuple[Tensor, Tensor], phi_rows: Tensor
    ) -> Tensor:
        """:meth:`forward` (no mask) where most nodes' φ are one row per node index.

        φ[i, n] = ``phi_rows[r]`` for the listed rows (i, n) = (``rows[0][r]``, ``rows[1][r]``),
        and ``phi_shared[n]`` (N, h) for every other (i, n). The same eq. 5, computed without the
        (B, N, h) tensor: scores and messages of the shared rows are two matrix products
        over the batch, the listed rows corrections on top. For the sonar, whose beams
        mostly return nothing (then a beam's node is the same in every step: about 99 % of
        the beams of a test-2 fit batch), that is cheaper than :meth:`forward`
        (``bench/distill.py``'s ``sonar_node`` prints both and the share).
        """
        bsz, n_nodes, hid = q.shape[0], phi_shared.shape[0], phi_shared.shape[1]
        heads = self.heads
        dh = q.shape[-1] // heads
        i, n = rows
        u = torch.einsum("bhd,hdk->bhk", q.view(bsz, heads, dh), self.key.weight.view(heads, dh, hid))
        scores = (u.reshape(bsz * heads, hid) @ phi_shared.T).view(bsz, heads, n_nodes)
        if i.numel() > 0:  # the listed rows' own scores replace the shared ones
            own = (u[i] * phi_rows[:, None, :]).sum(-1)  # (R, heads)
            flat = scores.transpose(1, 2).reshape(bsz * n_nodes, heads)
            scores = flat.index_put((i * n_nodes + n,), own).view(bsz, n_nodes, heads).transpose(1, 2)
        w = torch.softmax(scores * self.scale, -1)  # (B, heads, N)
        z = (w.reshape(bsz * heads, n_nodes) @ phi_shared).view(bsz, heads, hid)
        if i.numel() > 0:  # Σ_n w φ: the listed rows' difference from the shared φ on top
            diff = phi_rows - phi_shared[n]  # (R, h)
            z = z.index_add(0, i, w[i, :, n][:, :, None] * diff[:, None, :])
        msg = torch.einsum("bhk,hdk->bhd", z, self.value.weight.view(heads, dh, hid))
        return (msg + w.sum(-1)[..., None] * self.value.bias.view(heads, dh)).reshape(bsz, -1)


class RunningNorm(nn.Module):
    """Running mean/variance (parallel Welford, as in SB3's RunningMeanStd) as buffers.

    ``forward`` standardises and clips to ±``clip``; ``update`` folds in a batch. The
    buffers travel with the network's state dict, so a loaded policy normalises exactly
    as it did in training.
    """

    mean: Tensor
    var: Tensor
    count: Tensor

    def __init__(self, dim: int, enabled: bool = True, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        self.enabled = enabled
        self.clip = clip
        self.eps = eps
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        self._refresh()

    def _refresh(self) -> None:
        # float32 copies used in forward, recomputed only when the stats change.
        self._mean32 = self.mean.float()
        self._inv_std32 = (self.var + self.eps).rsqrt().float()

    def _load_from_state_dict(self, *args: Any, **kwargs: Any) -> None:
        super()._load_from_state_dict(*args, **kwargs)
        self._refresh()

    @torch.no_grad()
    def update(self, x: Tensor) -> None:
        if not self.enabled:
            return
        x = x.reshape(-1, x.shape[-1]).double()
        b_mean, b_var, b_count = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        delta = b_mean - self.mean
        total = self.count + b_count
        m2 = self.var * self.count + b_var * b_count + delta.square() * self.count * b_count / total
        self.mean.copy_(self.mean + delta * b_count / total)
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        self._refresh()

    def forward(self, x: Tensor) -> Tensor:
        if not self.enabled:
            return x
        return ((x - self._mean32) * self._inv_std32).clamp(-self.clip, self.clip)


# --------------------------------------------------------------------------- encoders (one step)


class InputScaling(nn.Module):
    """Fixed input scalings shared by the MarineFormer and the flat-MLP encoders.

    World positions / ``arena_half`` (m), speeds / ``max_steer_speed`` (m/s), sonar
    ranges / ``sonar_range``, tracked relative positions / ``tracker_range``, obstacle
    velocities / ``max_steer_speed``; the obstacle radius stays in metres.
    """

    ao_inv_scale: Tensor

    def __init__(self, env_cfg: EnvConfig) -> None:
        super().__init__()
        s, w = env_cfg.sensors, env_cfg.world
        self.pos_scale = w.arena_half
        self.speed_scale = w.max_steer_speed
        self.sonar_scale = s.sonar_range
        ao_scale = torch.ones(s.ao_features)
        ao_scale[0:2] = s.tracker_range  # relative position
        ao_scale[2:4] = w.max_steer_speed  # velocity
        ao_scale[4 : 4 + 2 * s.n_predictions] = s.tracker_range  # predicted relative positions
        self.register_buffer("ao_inv_scale", 1.0 / ao_scale, persistent=False)

    def ego_features(self, ego: Tensor) -> Tensor:
        """(B, 9) raw ego -> (B, 14) scaled features (before the running norm)."""
        p, vel, g = ego[:, 0:2], ego[:, 2:4], ego[:, 4:6]
        v, c, s = ego[:, 6:7], ego[:, 7:8], ego[:, 8:9]
        rel = g - p
        # rotate world -> USV frame: x along the heading, y to its left
        rel_b = torch.cat([c * rel[:, :1] + s * rel[:, 1:], -s * rel[:, :1] + c * rel[:, 1:]], -1)
        vel_b = torch.cat([c * vel[:, :1] + s * vel[:, 1:], -s * vel[:, :1] + c * vel[:, 1:]], -1)
        dist = rel.norm(dim=-1, keepdim=True)
        return torch.cat(
            [
                p / self.pos_scale,
                vel / self.speed_scale,
                g / self.pos_scale,
                v / self.speed_scale,
                c,
                s,
                rel_b / self.pos_scale,
                vel_b / self.speed_scale,
                dist / self.pos_scale,
            ],
            -1,
        )

    def ao(self, ao: Tensor, mask: Tensor) -> Tensor:
        """(B, M, F) raw tracked obstacles, mask (B, M) -> scaled, exactly zero in empty slots."""
        return ao * self.ao_inv_scale * mask[..., None]


class MarineEncoder(nn.Module):
    """Spatial part of Alg. 1 (steps 1–2): one step's observation dict -> h₀ (B, 3d)."""

    patch_index: Tensor
    beam_dir: Tensor

    def __init__(self, cfg: NetworkConfig, env_cfg: EnvConfig) -> None:
        super().__init__()
        d = cfg.d_model
        s = env_cfg.sensors
        self.scaling = InputScaling(env_cfg)
        self.ego_norm = RunningNorm(EGO_FEATURES, enabled=cfg.norm_obs)
        self.max_tracked = s.max_tracked

        # ego -> Q_cf = Φ_Q^cf(N_ego) (without the flow node: the ego embedding, query source)
        self.ego_net = _mlp([EGO_FEATURES, d, d])
        # cf: tanh(flow) -> CNN -> C_t tokens (one per output cell) -> K_cf, V_cf
        self.use_flow = not cfg.no_flow
        if self.use_flow:
            g = s.flow_grid
            c1, c2 = cfg.cnn_channels
            # Φ_cf: a 3x3 stride-2 convolution (padding 1), written as a patch gather +
            # Linear: the input needs no gradient, so forward and backward are one matmul
            # each, several times faster on CPU than a convolution kernel on an 8x8 map.
            # Then a 1x1 convolution -> C_t.
            stride = 2 if g >= 4 else 1
            starts = torch.arange(0, g, stride)
            offs = torch.arange(3)
            rows = (starts[:, None, None, None] + offs[None, None, :, None]).expand(-1, len(starts), 3, 3)
            cols = (starts[None, :, None, None] + offs[None, None, None, :]).expand(len(starts), -1, 3, 3)
            self.register_buffer("patch_index", (rows * (g + 2) + cols).reshape(-1), persistent=False)
            self.n_cells = len(starts) ** 2
            self.cnn_in = nn.Linear(2 * 9, c1)
            # attention over cells is blind to their order, so each output cell gets a
            # learned position embedding (what CoordConv's coordinate channels amount to)
            self.cell_embed = nn.Parameter(torch.zeros(self.n_cells, c1))
            self.cnn_out = nn.Sequential(nn.ReLU(), nn.Linear(c1, c2), nn.ReLU())
            self.cf_attn = KVAttention(c2, d, cfg.node_heads)  # K_cf, V_cf: 1x1-conv heads on C_t
            self.cf_norm = nn.LayerNorm(d)
        # so: per beam [range, hit, cos a, sin a, range*cos a, range*sin a] -> K_so, V_so
        # (the beam direction a is part of the node: attention alone is order-blind)
        half = s.sonar_fov / 2
        ang = torch.linspace(-half, half, s.n_beams) if s.n_beams > 1 else torch.zeros(1)
        self.register_buffer("beam_dir", torch.stack([ang.cos(), ang.sin()], -1), persistent=False)
        # K and V: separate linear heads on one shared hidden layer (cheaper than two MLPs)
        hn = cfg.node_hidden
        self.so_hidden = _mlp([6] + [hn] * cfg.node_layers, last_act=True)
        self.so_attn = KVAttention(hn, d, cfg.node_heads)
        self.so_q = nn.Linear(d, d)  # Q_so = Φ_Q^so(ε_cf)
        self.so_norm = nn.LayerNorm(d)
        # ao: [scaled O_j, sorted row j of A] -> hidden -> K_ao, V_ao
        self.use_align = not cfg.no_align
        if self.use_align:
            self.align_diag = nn.Parameter(torch.ones(s.ao_features))  # diagonal of D, eq. 6
        self.ao_in_obs = nn.Linear(s.ao_features, hn)
        # the first layer's weights on the alignment row, kept apart so that only the
        # columns of the slots actually in use are multiplied (see forward)
        self.ao_in_align = nn.Linear(s.max_tracked, hn, bias=False) if self.use_align else None
        # further per-obstacle layers (node_layers > 1) after the first
        self.ao_deep = _mlp([hn] * cfg.node_layers, last_act=True) if cfg.node_layers > 1 else None
        self.ao_attn = KVAttention(hn, d, cfg.node_heads)
        self.ao_q = nn.Linear(d, d)  # Q_ao = Φ_Q^ao(ε_cf)
        self.ao_norm = nn.LayerNorm(d)
        self.out_dim = 3 * d

    def update_normalizer(self, obs: Obs) -> None:
        assert isinstance(obs, dict)
        self.ego_norm.update(self.scaling.ego_features(obs["ego"].reshape(-1, EGO_DIM)))

    def alignment(self, o: Tensor, mask: Tensor) -> Tensor:
        """A = softmax(B D Dᵀ Bᵀ) (eq. 6) over the valid slots, each row sorted descending.

        o (B, M, F) scaled, zero in empty slots; mask (B, M) bool. Empty columns get
        zero weight and empty rows are zero. Each row is sorted before it augments its
        slot (eq. 7): the raw row is indexed by slot, so permuting the obstacles would
        change the features; sorted, the augmentation is a function of the set
        (tested: the output is invariant to permuting the ao slots).
        """
        bd = o * self.align_diag
        logits = torch.einsum("bif,bjf->bij", bd, bd)
        both = mask[:, :, None] & mask[:, None, :]
        a = torch.softmax(logits.masked_fill(~mask[:, None, :], _NEG), dim=-1) * both
        return a.sort(dim=-1, descending=True).values

    def _sonar_dense(self, so: Tensor, q_so: Tensor) -> Tensor:
        """The sonar node's attention message: φ of every beam of every step (B, beams, h)."""
        rng = so[..., 0:1] / self.scaling.sonar_scale
        bdir = self.beam_dir.expand(so.shape[0], -1, -1)
        phi_so = self.so_hidden(torch.cat([rng, so[..., 1:2], bdir, rng * bdir], -1))
        return self.so_attn(q_so, phi_so)

    def _sonar_sparse(self, so: Tensor, q_so: Tensor) -> Tensor:
        """The sonar node's attention message, as the dense form gives it, at a fraction of its cost.

        A beam without a return (range = ``sonar_range``, hit flag 0) has the same input, so
        the same φ, in every step: φ is computed once per beam for those and only for the
        beams with a return otherwise (:meth:`KVAttention.shared_keys`). Used in training
        (the fits' batches: exact up to float rounding, tested against the dense form).
        """
        rng = so[..., 0] / self.scaling.sonar_scale  # (B, beams)
        hit = so[..., 1]
        i, n = ((rng != 1.0) | (hit != 0.0)).nonzero(as_tuple=True)
        bdir = self.beam_dir
        free = torch.cat([torch.ones_like(bdir[:, :1]), torch.zeros_like(bdir[:, :1]), bdir, bdir], -1)
        r, d = rng[i, n, None], bdir[n]
        phi_rows = self.so_hidden(torch.cat([r, hit[i, n, None], d, r * d], -1))
        return self.so_attn.shared_keys(q_so, self.so_hidden(free), (i, n), phi_rows)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        ego = obs["ego"]
        bsz = ego.shape[0]
        e_ego = self.ego_net(self.ego_norm(self.scaling.ego_features(ego)))

        # cf node: ε_cf = Attention(Q_cf, K_cf, V_cf), with a residual + LayerNorm as in
        # a transformer block. The residual carries the ego state (goal!) into h0;
        # without it the goal would only steer attention weights over flow cells.
        if self.use_flow:
            cf = torch.tanh(obs["cf"]).permute(0, 3, 1, 2)  # (B, 2, G, G), rows i along the heading
            pad = nn.functional.pad(cf, (1, 1, 1, 1)).flatten(2)  # (B, 2, (G+2)^2)
            patches = pad.index_select(2, self.patch_index).view(bsz, 2, self.n_cells, 9)
            patches = patches.transpose(1, 2).reshape(bsz, self.n_cells, 18)
            c_t = self.cnn_out(self.cnn_in(patches) + self.cell_embed)  # (B, cells, c2)
            eps_cf = self.cf_norm(e_ego + self.cf_attn(e_ego, c_t))
        else:
            eps_cf = e_ego  # no_flow ablation: obstacle queries from the ego embedding

        # so node (all beams always present; "no return" is the hit flag)
        q_so = self.so_q(eps_cf)
        # acting: the dense form, which the shipped policies' evaluations were made with
        sonar = self._sonar_sparse if self.training else self._sonar_dense
        eps_so = self.so_norm(q_so + sonar(obs["so"], q_so))

        # ao node. Only the slots up to the batch's last valid one are computed: the
        # others are masked and would contribute exact zeros, so this is exact (and
        # typically 3-10x cheaper: few of the 30 slots are ever filled).
        mask = obs["ao_mask"] > 0.5
        q_ao = self.ao_q(eps_cf)
        used = mask.any(0).nonzero()
        if used.numel() == 0:
            attn_ao = torch.zeros_like(q_ao)  # nothing tracked: a finite zero message
        else:
            m_eff = int(used.max()) + 1
            m = mask[:, :m_eff]
            o = self.scaling.ao(obs["ao"][:, :m_eff], m)
            h = self.ao_in_obs(o)
            if self.ao_in_align is not None:
                # the sorted rows are zero beyond m_eff, so only m_eff weight columns matter
                h = h + self.alignment(o, m) @ self.ao_in_align.weight[:, :m_eff].T
            h = torch.relu(h)
            if self.ao_deep is not None:
                h = self.ao_deep(h)
            attn_ao = self.ao_attn(q_ao, h, m)
        eps_ao = self.ao_norm(q_ao + attn_ao)
        return torch.cat([eps_cf, eps_ao, eps_so], -1)  # h0 = [ε_cf, ε_ao, ε_so]


class FlatEncoder(nn.Module):
    """The ``mlp`` baseline: the whole observation scaled and flattened (or a Box vector) -> MLP."""

    def __init__(self, cfg: NetworkConfig, obs_space: gym.Space, env_cfg: EnvConfig | None) -> None:
        super().__init__()
        self.scaling: InputScaling | None = None
        if isinstance(obs_space, gym.spaces.Dict):
            if env_cfg is None:
                raise ConfigError("the flat encoder over the marine observation needs its EnvConfig")
            shapes = obs_shapes(env_cfg)
            self.scaling = InputScaling(env_cfg)
            self.norm = RunningNorm(EGO_FEATURES, enabled=cfg.norm_obs)  # ego features only
            in_dim = EGO_FEATURES + int(sum(np.prod(shapes[k]) for k in ("so", "ao", "ao_mask", "cf")))
        elif isinstance(obs_space, gym.spaces.Box):
            in_dim = int(np.prod(obs_space.shape))
            self.norm = RunningNorm(in_dim, enabled=cfg.norm_obs)
        else:
            raise ConfigError(f"unsupported observation space {obs_space}: a Box or the marine Dict")
        self.net = _mlp([in_dim, *cfg.mlp_hidden], act=nn.Tanh, last_act=True)
        self.out_dim = cfg.mlp_hidden[-1]

    def update_normalizer(self, obs: Obs) -> None:
        if self.scaling is not None:
            assert isinstance(obs, dict)
            self.norm.update(self.scaling.ego_features(obs["ego"].reshape(-1, EGO_DIM)))
        else:
            assert isinstance(obs, Tensor)
            self.norm.update(obs.reshape(-1, self.norm.mean.shape[0]))

    def forward(self, obs: Obs) -> Tensor:
        if self.scaling is None:
            assert isinstance(obs, Tensor)
            return self.net(self.norm(obs.reshape(obs.shape[0], -1)))
        assert isinstance(obs, dict)
        sc = self.scaling
        bsz = obs["ego"].shape[0]
        mask = obs["ao_mask"]
        so = obs["so"] * torch.tensor([1.0 / sc.sonar_scale, 1.0], dtype=obs["so"].dtype)
        x = torch.cat(
            [
                self.norm(sc.ego_features(obs["ego"])),
                so.reshape(bsz, -1),
                sc.ao(obs["ao"], mask).reshape(bsz, -1),
                mask,
                torch.tanh(obs["cf"]).reshape(bsz, -1),
            ],
            -1,
        )
        return self.net(x)


# --------------------------------------------------------------------------- temporal cores


class TransformerLayer(nn.Module):
    """Pre-LN causal transformer layer; each query attends over its own window of tau steps.

    Time enters through a learned relative-position bias per head and age (0 = now,
    T5-style) on the attention logits, not an absolute embedding: a step is at a
    different position in every window it belongs to, and a bias keeps the streaming
    and the sequence forward identical.
    """

    def __init__(self, d: int, n_heads: int, d_ff: int, tau: int) -> None:
        super().__init__()
        self.h, self.dh, self.tau = n_heads, d // n_heads, tau
        self.ln1 = nn.LayerNorm(d)
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)
        self.age_bias = nn.Parameter(torch.zeros(n_heads, tau))  # index: age = tau-1-slot
        self.ln2 = nn.LayerNorm(d)
        self.ff = nn.Sequential(nn.Linear(d, d_ff), nn.ReLU(), nn.Linear(d_ff, d))

    def qkv_of(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """(..., d) layer input -> query (..., d) and keys|values (..., 2d)."""
        d = x.shape[-1]
        q, kv = self.qkv(self.ln1(x)).split([d, 2 * d], -1)  # (split: one gradient, not two zero-filled)
        return q, kv

    def attend(self, x: Tensor, q: Tensor, ks: list[Tensor], vs: list[Tensor], mask: Tensor) -> Tensor:
        """Residual attention + feed-forward for queries of any leading shape.

        x, q (..., d); ks, vs: tau tensors (..., d) each, the window's keys and values, oldest
        first; mask (..., tau). Written as tau multiply-reduce steps over aligned tensors, so
        the sequence forward can pass shifted *views* of one (T, E) tensor and never
        materialises the (T, E, tau, d) windows. (Keys and values as views of separate
        tensors, not halves of one: the backward of each half-slice fills a zero gradient of
        the whole, which doubled this attention's forward + backward time on CPU.)
        """
        d = x.shape[-1]
        lead = x.shape[:-1]
        qh = q.reshape(*lead, self.h, self.dh) * (1.0 / math.sqrt(self.dh))
        logits = torch.stack([(qh * k.reshape(*lead, self.h, self.dh)).sum(-1) for k in ks], -1)
        logits = logits + self.age_bias.flip(-1)  # slot j has age tau-1-j
        m = mask[..., None, :]
        w = torch.softmax(logits.masked_fill(~m, _NEG), -1) * m  # (..., H, tau)
        att = sum(w[..., j, None] * v.reshape(*lead, self.h, self.dh) for j, v in enumerate(vs))
        assert isinstance(att, Tensor)
        y = x + self.out(att.reshape(*lead, d))
        return y + self.ff(self.ln2(y))


class TransformerCore(nn.Module):
    """Causal transformer over each episode's last tau h₀ (Alg. 1 step 3)."""

    def __init__(self, in_dim: int, cfg: NetworkConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.tau, self.d, self.n_layers = cfg.tau, d, cfg.n_layers
        self.proj = nn.Linear(in_dim, d)
        self.layers = nn.ModuleList(
            TransformerLayer(d, cfg.n_heads, cfg.d_ff, cfg.tau) for _ in range(cfg.n_layers)
        )
        self.ln_f = nn.LayerNorm(d)
        self.out_dim = d
        # exact streaming == sequence needs this many preceding raw steps before a chunk
        self.context_len = cfg.n_layers * (cfg.tau - 1)

    def _layers(self) -> list[TransformerLayer]:
        return cast(list[TransformerLayer], list(self.layers))

    def initial_state(self, n: int, device: torch.device) -> MemoryState:
        return MemoryState(
            torch.zeros(self.n_layers, n, self.tau, 2 * self.d, device=device),
            torch.zeros(n, self.tau, dtype=torch.bool, device=device),
            torch.zeros(n, 0, device=device),
        )

    def step(self, h0: Tensor, starts: Tensor, state: MemoryState) -> tuple[Tensor, MemoryState]:
        valid = torch.cat([state.valid[:, 1:] & ~starts[:, None], starts.new_ones(starts.shape[0], 1)], 1)
        x = self.proj(h0)
        new_kv = []
        for layer, buf in zip(self._layers(), state.tokens, strict=True):
            q, kv = layer.qkv_of(x)
            window = torch.cat([buf[:, 1:], kv[:, None]], 1)  # cached keys|values, newest last
            new_kv.append(window)
            d = x.shape[-1]
            x = layer.attend(x, q, list(window[..., :d].unbind(1)), list(window[..., d:].unbind(1)), valid)
        return self.ln_f(x), MemoryState(torch.stack(new_kv), valid, state.hidden)

    def sequence(self, h0: Tensor, starts: Tensor, hidden0: Tensor | None = None) -> Tensor:
        """h0 (T, E, in), starts (T, E) bool -> (T, E, d) with a banded episode-aware mask."""
        t_len, e, _ = h0.shape
        tau = self.tau
        ep = torch.cumsum(starts.long(), 0)  # episode id per step
        ep_pad = torch.cat([ep.new_full((tau - 1, e), -1), ep], 0)
        ep_win = ep_pad.unfold(0, tau, 1)  # (T, E, tau): ids of the window's steps, oldest first
        mask = ep_win == ep[:, :, None]
        x = self.proj(h0)
        d = self.d
        for layer in self._layers():
            q, kv = layer.qkv_of(x)  # K, V of every step computed once
            k, v = (torch.cat([y.new_zeros(tau - 1, e, d), y], 0) for y in kv.split(d, -1))
            # window slot j of step t is step t-(tau-1)+j: shifted views of the padded K and V
            x = layer.attend(
                x, q, [k[j : j + t_len] for j in range(tau)], [v[j : j + t_len] for j in range(tau)], mask
            )
        return self.ln_f(x)


class GRUCore(nn.Module):
    """GRU in place of the transformer (PPO+GRU row); hidden reset at episode starts."""

    def __init__(self, in_dim: int, cfg: NetworkConfig) -> None:
        super().__init__()
        self.d = cfg.d_model
        self.proj = nn.Linear(in_dim, self.d)
        self.cell = nn.GRUCell(self.d, self.d)
        self.out_dim = self.d
        self.context_len = 0  # the hidden state at the chunk start is stored instead

    def initial_state(self, n: int, device: torch.device) -> MemoryState:
        return MemoryState(
            torch.zeros(0, n, 0, 0, device=device),
            torch.zeros(n, 0, dtype=torch.bool, device=device),
            torch.zeros(n, self.d, device=device),
        )

    def step(self, h0: Tensor, starts: Tensor, state: MemoryState) -> tuple[Tensor, MemoryState]:
        h = self.cell(torch.relu(self.proj(h0)), state.hidden * (~starts)[:, None])
        return h, MemoryState(state.tokens, state.valid, h)

    def sequence(self, h0: Tensor, starts: Tensor, hidden0: Tensor | None = None) -> Tensor:
        x = torch.relu(self.proj(h0))
        h = hidden0 if hidden0 is not None else x.new_zeros(x.shape[1], self.d)
        keep = (~starts)[..., None].to(x.dtype)
        outs = []
        for t in range(x.shape[0]):
            h = self.cell(x[t], h * keep[t])
            outs.append(h)
        return torch.stack(outs)


class NoCore(nn.Module):
    """No memory (the ``mlp`` baseline)."""

    def __init__(self, in_dim: int) -> None:
        super().__init__()
        self.out_dim = in_dim
        self.context_len = 0

    def initial_state(self, n: int, device: torch.device) -> MemoryState:
        return MemoryState(
            torch.zeros(0, n, 0, 0, device=device),
            torch.zeros(n, 0, dtype=torch.bool, device=device),
            torch.zeros(n, 0, device=device),
        )

    def step(self, h0: Tensor, starts: Tensor, state: MemoryState) -> tuple[Tensor, MemoryState]:
        return h0, state

    def sequence(self, h0: Tensor, starts: Tensor, hidden0: Tensor | None = None) -> Tensor:
        return h0


# --------------------------------------------------------------------------- backbone + heads


def _flatten_obs(obs: Obs, n: int) -> Obs:
    """Merge the leading (T, E) axes of every entry into one axis of size n."""
    if isinstance(obs, dict):
        return {k: v.reshape(n, *v.shape[2:]) for k, v in obs.items()}
    return obs.reshape(n, *obs.shape[2:])


class Backbone(nn.Module):
    """Encoder (one step -> h₀) + temporal core; shared by the actor and the critic."""

    def __init__(self, cfg: NetworkConfig, obs_space: gym.Space, env_cfg: EnvConfig | None = None) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        is_marine = isinstance(obs_space, gym.spaces.Dict)
        if cfg.arch == "mlp" or not is_marine:
            self.encoder: MarineEncoder | FlatEncoder = FlatEncoder(cfg, obs_space, env_cfg)
        else:
            if env_cfg is None:
                raise ConfigError("the marineformer/gru encoders need the EnvConfig of the observations")
            self.encoder = MarineEncoder(cfg, env_cfg)
        in_dim = int(self.encoder.out_dim)
        if cfg.arch == "marineformer":
            self.core: TransformerCore | GRUCore | NoCore = TransformerCore(in_dim, cfg)
        elif cfg.arch == "gru":
            self.core = GRUCore(in_dim, cfg)
        else:
            self.core = NoCore(in_dim)
        self.out_dim = int(self.core.out_dim)

    @property
    def context_len(self) -> int:
        """Raw steps before a training chunk that :meth:`sequence` needs to match :meth:`step`."""
        return int(self.core.context_len)

    @property
    def is_recurrent(self) -> bool:
        return self.cfg.arch != "mlp"

    def initial_state(self, n: int) -> MemoryState:
        return self.core.initial_state(n, next(self.parameters()).device)

    def update_normalizer(self, obs: Obs) -> None:
        """Fold a batch of raw observations (any leading shape) into the running input norm."""
        self.encoder.update_normalizer(obs)

    def step(self, obs: Obs, starts: Tensor, state: MemoryState) -> tuple[Tensor, MemoryState]:
        """Streaming forward: obs (E, ...), starts (E,) bool (first step of an episode)."""
        return self.core.step(self.encoder(obs), starts, state)

    def sequence(self, obs: Obs, starts: Tensor, hidden0: Tensor | None = None) -> Tensor:
        """Chunk forward: obs (T, E, ...), starts (T, E) bool -> features (T, E, out_dim).

        Step t sees only steps ≤ t of its own episode (and at most tau of them). Steps
        before the chunk are unknown: prepend ``context_len`` raw steps to reproduce
        the streaming forward exactly (GRU: pass its hidden state ``hidden0`` instead).
        """
        t_len, e = starts.shape
        h0 = self.encoder(_flatten_obs(obs, t_len * e))
        return self.core.sequence(h0.view(t_len, e, -1), starts, hidden0)

    def state_from_context(self, obs: Obs, starts: Tensor, state: MemoryState) -> MemoryState:
        """Streaming memory after the raw context steps obs (P, E, ...) (transformer only).

        Recomputes the ring buffers from raw observations with the current weights
        (after an update), replaying the steps from an empty memory, exactly as
        :meth:`sequence` sees a chunk's context. GRU/MLP: ``state`` is returned as is.
        """
        if not isinstance(self.core, TransformerCore):
            return state
        n_ctx, e = starts.shape
        state = self.initial_state(e)
        for t in range(n_ctx):
            o_t = {k: v[t] for k, v in obs.items()} if isinstance(obs, dict) else obs[t]
            _, state = self.step(o_t, starts[t], state)
        return state

    def window(self, obs: Obs, valid: Tensor) -> Tensor:
        """Features of the last step of stacked windows: obs (B, W, ...), valid (B, W) bool.

        For frame-stacking adapters (SB3): invalid frames (before the episode start) are
        ignored; the first valid frame starts the episode.
        """
        if isinstance(obs, dict):
            seq_obs: Obs = {k: x.transpose(0, 1) for k, x in obs.items()}
        else:
            seq_obs = obs.transpose(0, 1)
        v = valid.transpose(0, 1)
        prev = torch.cat([torch.zeros_like(v[:1]), v[:-1]], 0)
        starts = ~v | ~prev
        return self.sequence(seq_obs, starts)[-1]


class BinnedActionHead(nn.Module):
    """Actor head over K bins per action dimension, centres ``linspace(-1, 1, K)`` (pre-scaling).

    Trained by cross-entropy against two-hot targets (a label between two centres splits its
    weight between them, so any value in [-1, 1] is representable); ``forward`` decodes the
    probability-weighted centre of the most likely bin and its two neighbours. That is a mode,
    not the mean: where the teacher switches between manoeuvres (turn hard, or hold the
    heading), a regression head learns their average, a half turn that neither plan takes.
    With 21 bins every manoeuvre of the planner (0, ±0.5, ±1 of the limit) is a centre.
    """

    centres: Tensor

    def __init__(self, net: nn.Module, action_dim: int, bins: int) -> None:
        super().__init__()
        self.net = net  # features -> action_dim * bins logits
        self.action_dim, self.bins = action_dim, bins
        k = torch.arange(bins, dtype=torch.float64)  # (2k - (K-1)) / (K-1): 0 and ±0.5 exactly
        self.register_buffer("centres", ((2 * k - (bins - 1)) / (bins - 1)).float(), persistent=False)

    def logits(self, feat: Tensor) -> Tensor:
        """(..., f) -> (..., action_dim, bins)."""
        return self.net(feat).unflatten(-1, (self.action_dim, self.bins))

    def forward(self, feat: Tensor) -> Tensor:
        p = torch.softmax(self.logits(feat), -1)
        near = p.argmax(-1, keepdim=True) + torch.arange(-1, 2, device=p.device)  # (..., A, 3)
        inside = (near >= 0) & (near < self.bins)
        near = near.clamp(0, self.bins - 1)
        w = p.gather(-1, near) * inside
        return (w * self.centres[near]).sum(-1) / w.sum(-1)

    def loss(self, feat: Tensor, target: Tensor) -> Tensor:
        """Cross-entropy of the bins against two-hot ``target`` (..., action_dim) in [-1, 1], summed over dims."""
        x = (target.clamp(-1.0, 1.0) + 1.0) * (0.5 * (self.bins - 1))
        lo = x.floor().clamp(max=self.bins - 2)
        frac = (x - lo)[..., None]
        lo_i = lo.long()[..., None]
        logp = torch.log_softmax(self.logits(feat), -1)
        nll = -((1.0 - frac) * logp.gather(-1, lo_i) + frac * logp.gather(-1, lo_i + 1))
        return nll.squeeze(-1).sum(-1)


class ActorCritic(nn.Module):
    """Shared backbone, a Gaussian actor head (state-independent log-std) and a critic head.

    The actor's Gaussian lives in the pre-scaling space u in which ±1 is the action
    limit; see :mod:`marineformer.algos.common.distributions` for the clipping choice.
    """

    def __init__(
        self, cfg: NetworkConfig, obs_space: gym.Space, action_dim: int, env_cfg: EnvConfig | None = None
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.backbone = Backbone(cfg, obs_space, env_cfg)
        f = self.backbone.out_dim
        out = nn.Linear(cfg.head_hidden or f, action_dim * (cfg.action_bins or 1))
        head: nn.Module = (
            nn.Sequential(nn.Linear(f, cfg.head_hidden), nn.ReLU(), out) if cfg.head_hidden else out
        )
        # actor_mean(feat) is the deterministic action either way (the binned head decodes its mode)
        self.actor_mean: nn.Module = (
            BinnedActionHead(head, action_dim, cfg.action_bins) if cfg.action_bins else head
        )
        self.log_std = nn.Parameter(torch.full((action_dim,), float(cfg.log_std_init)))
        self.critic = nn.Linear(f, 1)
        # PPO-style orthogonal init of the heads (cleanrl / SB3): small actor outputs
        nn.init.orthogonal_(out.weight, 0.01)
        nn.init.zeros_(out.bias)
        nn.init.orthogonal_(self.critic.weight, 1.0)
        nn.init.zeros_(self.critic.bias)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def heads(self, feat: Tensor) -> tuple[Tensor, Tensor]:
        """features (..., f) -> (action mean (..., A), value (...))."""
        return self.actor_mean(feat), self.critic(feat).squeeze(-1)


def build_actor_critic(
    cfg: NetworkConfig,
    env_cfg: EnvConfig | None = None,
    obs_space: gym.Space | None = None,
    action_dim: int = 2,
    seed: int | None = None,
) -> ActorCritic:
    """Build the network for the marine observation layout (default) or a given Box space.

    ``seed`` fixes the initial weights (an untrained policy is then reproducible).
    """
    if obs_space is None:
        from marineformer.spaces import observation_space

        env_cfg = env_cfg or EnvConfig()
        obs_space = observation_space(env_cfg)
    if seed is not None:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return ActorCritic(cfg, obs_space, action_dim, env_cfg)
    return ActorCritic(cfg, obs_space, action_dim, env_cfg)
