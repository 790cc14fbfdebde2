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

With the memory features in the observation (``SensorConfig.memory``: the episode's maps,
docs/spec.md §8b) the marineformer and gru encoders read them as further tokens of the cf and so
nodes and further features of the ao nodes (:class:`~marineformer.nn.encoders.MarineEncoder`);
the other variants refuse them.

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

import gymnasium as gym
import torch
from torch import Tensor, nn

from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.nn.config import ARCHS, Q_HEADS, NetworkConfig
from marineformer.nn.encoders import EGO_FEATURES, FlatEncoder, InputScaling, MarineEncoder
from marineformer.nn.layers import KVAttention, Obs, RunningNorm, make_mlp, masked_attention
from marineformer.nn.lin import LinEncoder, QHead
from marineformer.nn.temporal import GRUCore, MemoryState, NoCore, TransformerCore, TransformerLayer
from marineformer.spaces import MEMORY_KEYS

__all__ = [
    "NetworkConfig",
    "MemoryState",
    "Obs",
    "Backbone",
    "ActorCritic",
    "RunningNorm",
    "build_actor_critic",
    "masked_attention",
    # re-exported from the modules they live in (nn/config, nn/layers, nn/encoders, nn/temporal)
    "ARCHS",
    "Q_HEADS",
    "EGO_FEATURES",
    "FlatEncoder",
    "InputScaling",
    "KVAttention",
    "MarineEncoder",
    "GRUCore",
    "NoCore",
    "TransformerCore",
    "TransformerLayer",
    "make_mlp",
]


# --------------------------------------------------------------------------- backbone + heads


def _flatten_obs(obs: Obs, n: int) -> Obs:
    """Merge the leading (T, E) axes of every entry into one axis of size n."""
    if isinstance(obs, dict):
        return {k: v.reshape(n, *v.shape[2:]) for k, v in obs.items()}
    return obs.reshape(n, *obs.shape[2:])


def _check_memory_keys(cfg: NetworkConfig, obs_space: gym.spaces.Dict, env_cfg: EnvConfig | None) -> None:
    """ConfigError unless the space holds the memory features exactly when ``env_cfg`` turns them on,
    and only for a network that reads them (the marineformer and gru encoders): none is ignored."""
    have = set(MEMORY_KEYS) & set(obs_space.spaces)
    want = env_cfg is not None and env_cfg.sensors.memory
    if (have and have != set(MEMORY_KEYS)) or bool(have) != want:
        raise ConfigError(
            f"the observation space has memory keys {sorted(have)} but its env config says "
            f"sensors.memory={want}: build the space from the env config (spaces.observation_space)"
        )
    if have and cfg.arch not in ("marineformer", "gru"):
        raise ConfigError(
            f"network.arch={cfg.arch!r} does not read the memory features (mem_*): use arch marineformer or "
            "gru, or set sensors.memory=false"
        )


class Backbone(nn.Module):
    """Encoder (one step -> h₀) + temporal core; shared by the actor and the critic."""

    def __init__(self, cfg: NetworkConfig, obs_space: gym.Space, env_cfg: EnvConfig | None = None) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        is_marine = isinstance(obs_space, gym.spaces.Dict)
        if isinstance(obs_space, gym.spaces.Dict):  # the memory features are read, or refused
            _check_memory_keys(cfg, obs_space, env_cfg)
        if cfg.arch == "lin" and is_marine:
            if env_cfg is None:
                raise ConfigError("the lin encoders need the EnvConfig of the observations")
            self.encoder: MarineEncoder | FlatEncoder | LinEncoder = LinEncoder(cfg, env_cfg)
        elif cfg.arch in ("mlp", "lin") or not is_marine:
            self.encoder = FlatEncoder(cfg, obs_space, env_cfg)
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
        return self.cfg.arch in ("marineformer", "gru")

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
        out = nn.Linear(cfg.head_hidden or f, action_dim)
        # actor_mean(feat) is the deterministic action either way (a Q head takes its greedy action)
        self.actor_mean: nn.Module = (
            nn.Sequential(nn.Linear(f, cfg.head_hidden), nn.ReLU(), out) if cfg.head_hidden else out
        )
        if cfg.q_head:
            risk = isinstance(self.backbone.encoder, LinEncoder)
            self.actor_mean = QHead(f, cfg.head_hidden or 128, cfg.q_head, cfg.n_quantiles, risk)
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
