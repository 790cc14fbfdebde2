"""One step's observation -> h₀: the MarineFormer graph encoder (paper Alg. 1, steps 1–2) and the flat MLP encoder."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor, nn

from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.nn.config import NetworkConfig
from marineformer.nn.layers import MASK_NEG, KVAttention, Obs, RunningNorm, make_mlp
from marineformer.spaces import EGO_DIM, obs_shapes

__all__ = ["EGO_FEATURES", "InputScaling", "MarineEncoder", "FlatEncoder"]

EGO_FEATURES = EGO_DIM + 5  # raw ego + goal (x, y) and velocity (x, y) in the USV frame + goal distance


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
    """Spatial part of Alg. 1 (steps 1–2): one step's observation dict -> h₀ (B, 3d).

    With the memory features (``env_cfg.sensors.memory``: the ``mem_*`` keys, docs/spec.md §8b)
    each node also reads the episode's maps, with modules of its own (a network without them has
    exactly the parameters it had before): the cf node attends over one token per memory-grid cell
    (tanh of its flow and its position; masked by ``mem_cf_mask``) beside the flow-grid tokens; the
    sonar node over one token per memory disc (its position, radius and surface distance; masked by
    ``mem_so_mask``) beside the beams, in the dense form in training too; each obstacle's first
    layer takes its ``mem_ao`` forecasts (over the horizon's top speed, zero in empty slots) beside
    its ``ao`` features. The alignment matrix stays a function of the ``ao`` features.
    """

    patch_index: Tensor
    beam_dir: Tensor
    mem_cell_pos: Tensor
    mem_ao_inv_scale: Tensor

    def __init__(self, cfg: NetworkConfig, env_cfg: EnvConfig) -> None:
        super().__init__()
        d = cfg.d_model
        s = env_cfg.sensors
        self.scaling = InputScaling(env_cfg)
        self.ego_norm = RunningNorm(EGO_FEATURES, enabled=cfg.norm_obs)
        self.max_tracked = s.max_tracked
        # every obstacle slot, masked, instead of the batch's used ones: a shape that does not depend
        # on the data, for a traced forward (nn.traced); the same result up to float rounding
        self.all_slots = False

        # ego -> Q_cf = Φ_Q^cf(N_ego) (without the flow node: the ego embedding, query source)
        self.ego_net = make_mlp([EGO_FEATURES, d, d])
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
        self.so_hidden = make_mlp([6] + [hn] * cfg.node_layers, last_act=True)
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
        self.ao_deep = make_mlp([hn] * cfg.node_layers, last_act=True) if cfg.node_layers > 1 else None
        self.ao_attn = KVAttention(hn, d, cfg.node_heads)
        self.ao_q = nn.Linear(d, d)  # Q_ao = Φ_Q^ao(ε_cf)
        self.ao_norm = nn.LayerNorm(d)
        self.out_dim = 3 * d
        self.memory = bool(s.memory)
        if self.memory:
            self._memory_modules(cfg, env_cfg)

    def _memory_modules(self, cfg: NetworkConfig, env_cfg: EnvConfig) -> None:
        """The memory features' token encoders (class docstring)."""
        s, w = env_cfg.sensors, env_cfg.world
        if not self.use_flow:
            raise ConfigError(
                "network.no_flow=true has no flow node to read the memory current grid (mem_cf): "
                "set sensors.memory=false or network.no_flow=false"
            )
        gm, half = s.memory_grid, s.memory_extent / 2
        cells = (torch.arange(gm, dtype=torch.float32) + 0.5) * s.memory_extent / gm - half
        pos = torch.stack(torch.meshgrid(cells, cells, indexing="ij"), -1).reshape(-1, 2) / half
        self.register_buffer("mem_cell_pos", pos, persistent=False)  # cell centres over the half extent
        c1, c2 = cfg.cnn_channels
        self.mem_cf_net = make_mlp([4, c1, c2], last_act=True)  # [tanh(u), tanh(v), x, y] -> a cf token
        self.mem_range = s.memory_range
        self.mem_so_hidden = make_mlp([4] + [cfg.node_hidden] * cfg.node_layers, last_act=True)
        self.ao_in_mem = nn.Linear(s.memory_ao_features, cfg.node_hidden, bias=False)
        scale = torch.tensor([w.max_steer_speed * h for h in s.memory_horizons]).repeat_interleave(2)
        self.register_buffer("mem_ao_inv_scale", 1.0 / scale, persistent=False)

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
        a = torch.softmax(logits.masked_fill(~mask[:, None, :], MASK_NEG), dim=-1) * both
        return a.sort(dim=-1, descending=True).values

    def _sonar_phi(self, so: Tensor) -> Tensor:
        """φ of every beam of every step (B, beams, h)."""
        rng = so[..., 0:1] / self.scaling.sonar_scale
        bdir = self.beam_dir.expand(so.shape[0], -1, -1)
        return self.so_hidden(torch.cat([rng, so[..., 1:2], bdir, rng * bdir], -1))

    def _sonar_dense(self, so: Tensor, q_so: Tensor) -> Tensor:
        """The sonar node's attention message: φ of every beam of every step (B, beams, h)."""
        return self.so_attn(q_so, self._sonar_phi(so))

    def _sonar_memory(self, obs: dict[str, Tensor], q_so: Tensor) -> Tensor:
        """The sonar node's message over the beams and the static map's discs (masked)."""
        disc = obs["mem_so"]
        xy, r = disc[..., 0:2], disc[..., 2:3]
        gap = xy.norm(dim=-1, keepdim=True) - r
        mask = obs["mem_so_mask"] > 0.5
        feats = torch.cat([xy / self.mem_range, r, gap / self.mem_range], -1) * mask[..., None]
        beams = self._sonar_phi(obs["so"])
        phi = torch.cat([beams, self.mem_so_hidden(feats)], 1)
        every = torch.ones(beams.shape[:2], dtype=torch.bool, device=beams.device)
        return self.so_attn(q_so, phi, torch.cat([every, mask], 1))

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
            if self.memory:  # the memory grid's cells as tokens beside the flow grid's (masked)
                cells = torch.cat(
                    [torch.tanh(obs["mem_cf"]).reshape(bsz, -1, 2), self.mem_cell_pos.expand(bsz, -1, -1)], -1
                )
                tokens = torch.cat([c_t, self.mem_cf_net(cells)], 1)
                every = torch.ones(c_t.shape[:2], dtype=torch.bool, device=c_t.device)
                mask_cf = torch.cat([every, obs["mem_cf_mask"].reshape(bsz, -1) > 0.5], 1)
                eps_cf = self.cf_norm(e_ego + self.cf_attn(e_ego, tokens, mask_cf))
            else:
                eps_cf = self.cf_norm(e_ego + self.cf_attn(e_ego, c_t))
        else:
            eps_cf = e_ego  # no_flow ablation: obstacle queries from the ego embedding

        # so node (all beams always present; "no return" is the hit flag)
        q_so = self.so_q(eps_cf)
        # acting: the dense form, which the shipped policies' evaluations were made with
        if self.memory:
            eps_so = self.so_norm(q_so + self._sonar_memory(obs, q_so))
        else:
            sonar = self._sonar_sparse if self.training else self._sonar_dense
            eps_so = self.so_norm(q_so + sonar(obs["so"], q_so))

        # ao node. Only the slots up to the batch's last valid one are computed: the
        # others are masked and would contribute exact zeros, so this is exact (and
        # typically 3-10x cheaper: few of the 30 slots are ever filled).
        mask = obs["ao_mask"] > 0.5
        q_ao = self.ao_q(eps_cf)
        used = None if self.all_slots else mask.any(0).nonzero()
        if used is not None and used.numel() == 0:
            attn_ao = torch.zeros_like(q_ao)  # nothing tracked: a finite zero message
        else:
            m_eff = mask.shape[1] if used is None else int(used.max()) + 1
            m = mask[:, :m_eff]
            o = self.scaling.ao(obs["ao"][:, :m_eff], m)
            h = self.ao_in_obs(o)
            if self.memory:  # each slot's forecasts, appended to its features (the same first layer)
                h = h + self.ao_in_mem(obs["mem_ao"][:, :m_eff] * self.mem_ao_inv_scale * m[..., None])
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
        self.net = make_mlp([in_dim, *cfg.mlp_hidden], act=nn.Tanh, last_act=True)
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
        so = obs["so"] * torch.tensor(
            [1.0 / sc.sonar_scale, 1.0], dtype=obs["so"].dtype, device=obs["so"].device
        )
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
