"""A learned forecaster of the tracked obstacles: a small attention model over the tracks' histories.

For each tracked obstacle (the *target*), in a frame along its present velocity (heading 0 when it
stands still), centred on it:

- the target's own last ``history`` steps from its track (position relative to now, velocity, a
  seen flag), its speed, its top speed so far, its world position and the frame's axes (so that
  the arena's edges, where goals lie inside, can be read);
- tokens of the other tracked obstacles (relative position, relative velocity, distance, at most
  ``neighbours`` nearest) and of the nearest static-map discs (relative position, radius, at most
  ``statics``), each masked when absent;

an MLP embeds the target, one attention layer per token kind reads the others, and a head gives
the displacement *beyond constant velocity* at every ``stride`` steps up to the horizon (linear
between them, zero now). Trained by supervised learning on simulator trajectories of training seeds
(``marineformer forecaster``, recipe ``configs/forecaster.toml``); stored as safetensors + JSON.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor, nn

from marineformer.errors import ConfigError
from marineformer.nn.layers import MASK_NEG, make_mlp, masked_attention

if TYPE_CHECKING:
    from marineformer.mapping.tracks import TrackTable

__all__ = ["ForecasterConfig", "ForecastNet", "LearnedForecaster", "load_forecaster", "SHIPPED_FORECASTER"]

SHIPPED_FORECASTER = Path(__file__).resolve().parents[3] / "models" / "forecaster"


@dataclass(frozen=True)
class ForecasterConfig:
    history: int = 8  # steps of the target's history read
    neighbours: int = 8  # other tracks read, nearest first
    statics: int = 4  # static-map discs read, nearest first
    horizon: int = 60  # steps forecast (15 s)
    stride: int = 4  # an output every this many steps
    hidden: int = 64
    speed_max: float = 2.0  # m/s, the obstacles' top speed (clips the speed features)
    arena_half: float = 20.0

    @property
    def outputs(self) -> int:
        return self.horizon // self.stride

    def validate(self) -> ForecasterConfig:
        for k, v in asdict(self).items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"forecaster.{k}={v!r}: give a number > 0")
        if self.horizon % self.stride:
            raise ConfigError(
                f"forecaster.horizon={self.horizon} must be a multiple of forecaster.stride={self.stride}"
            )
        return self


class ForecastNet(nn.Module):
    def __init__(self, cfg: ForecasterConfig) -> None:
        super().__init__()
        self.cfg = cfg
        h = cfg.hidden
        self.target = make_mlp([cfg.history * 5 + 8, h, h], last_act=True)
        self.nb = make_mlp([5, h, h], last_act=True)
        self.st = make_mlp([3, h, h], last_act=True)
        self.q_nb = nn.Linear(h, h)
        self.q_st = nn.Linear(h, h)
        self.head = make_mlp([3 * h, h, 2 * cfg.outputs])

    def forward(self, target: Tensor, nb: Tensor, nb_mask: Tensor, st: Tensor, st_mask: Tensor) -> Tensor:
        """(B, outputs, 2): displacement beyond constant velocity, in the target's frame."""
        t = self.target(target)
        hn, hs = self.nb(nb), self.st(st)  # each token's embedding is its key and its value
        a = masked_attention(self.q_nb(t), hn, hn, nb_mask)
        b = masked_attention(self.q_st(t), hs, hs, st_mask)
        return self.head(torch.cat([t, a, b], -1)).view(-1, self.cfg.outputs, 2)


def features(
    cfg: ForecasterConfig,
    tracks: TrackTable,
    ids: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    static_pos: np.ndarray,
    static_r: np.ndarray,
) -> tuple[np.ndarray, ...]:
    """The network's inputs for each report of this step (module docstring) and each target's frame
    (n, 2, 2) (columns: the frame's axes in the world frame)."""
    n = pos.shape[0]
    L = cfg.history
    sp = np.hypot(vel[:, 0], vel[:, 1])
    ex = np.where(sp[:, None] > 1e-6, vel / np.maximum(sp, 1e-9)[:, None], np.array([1.0, 0.0]))
    ey = np.stack([-ex[:, 1], ex[:, 0]], 1)
    frame = np.stack([ex, ey], 2)  # (n, 2, 2): world = frame @ local

    tgt = np.zeros((n, L * 5 + 8), np.float32)
    hist = tracks.histories(ids)[:, -L:]  # (n, L, 5)
    seen = np.isfinite(hist[..., 0])
    rel = np.where(seen[..., None], hist[..., 1:3] - pos[:, None], 0.0)
    hv = np.where(seen[..., None], hist[..., 3:5], 0.0)
    block = np.concatenate(
        [np.einsum("nli,nij->nlj", rel, frame), np.einsum("nli,nij->nlj", hv, frame) / cfg.speed_max, seen[..., None]],
        2,
    )
    tgt[:, : L * 5] = block.reshape(n, L * 5)
    ids = np.asarray(ids, np.int64)
    top = np.where(ids >= 0, tracks.top_speed[np.maximum(ids, 0)], sp)
    tgt[:, L * 5 :] = np.stack(
        [
            np.minimum(sp, 2 * cfg.speed_max) / cfg.speed_max,
            np.minimum(top, 2 * cfg.speed_max) / cfg.speed_max,
            pos[:, 0] / cfg.arena_half,
            pos[:, 1] / cfg.arena_half,
            ex[:, 0],
            ex[:, 1],
            # distance to the arena's edge along and across the heading, scaled
            _edges(pos, ex, cfg.arena_half) / (2 * cfg.arena_half),
            _edges(pos, -ex, cfg.arena_half) / (2 * cfg.arena_half),
        ],
        1,
    )
    N = cfg.neighbours
    nb = np.zeros((n, N, 5), np.float32)
    nb_mask = np.zeros((n, N), np.bool_)
    if n > 1:
        d = np.hypot(pos[None, :, 0] - pos[:, None, 0], pos[None, :, 1] - pos[:, None, 1])
        np.fill_diagonal(d, np.inf)
        order = np.argsort(d, 1)[:, :N]  # (n, k): each target's nearest others (never itself: inf last)
        k = order.shape[1]
        dn = np.take_along_axis(d, order, 1)
        ok = np.isfinite(dn)
        nb[:, :k, 0:2] = np.einsum("nki,nij->nkj", pos[order] - pos[:, None], frame)
        nb[:, :k, 2:4] = np.einsum("nki,nij->nkj", vel[order] - vel[:, None], frame) / cfg.speed_max
        nb[:, :k, 4] = np.where(ok, dn, 0.0) / 10.0
        nb[:, :k] = np.where(ok[..., None], nb[:, :k], 0.0)
        nb_mask[:, :k] = ok
    S = cfg.statics
    st = np.zeros((n, S, 3), np.float32)
    st_mask = np.zeros((n, S), np.bool_)
    if static_pos.shape[0]:
        d = np.hypot(static_pos[None, :, 0] - pos[:, None, 0], static_pos[None, :, 1] - pos[:, None, 1])
        order = np.argsort(d, 1)[:, :S]
        k = order.shape[1]
        st[:, :k, 0:2] = np.einsum("nki,nij->nkj", static_pos[order] - pos[:, None], frame)
        st[:, :k, 2] = static_r[order]
        st_mask[:, :k] = True
    return tgt, nb, nb_mask, st, st_mask, frame


def _edges(p: np.ndarray, d: np.ndarray, half: float) -> np.ndarray:
    """(n,) distance from each point p along its direction d to the square arena's edge, in [0, 2 half]."""
    moving = np.abs(d) > 1e-9
    wall = np.where(d > 0, half, -half)
    ts = np.where(moving, (wall - p) / np.where(moving, d, 1.0), np.inf).min(1)
    return np.where(np.isfinite(ts), np.clip(ts, 0.0, 2 * half), 2 * half)


def _mlp_layers(seq: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """A ``make_mlp`` Sequential as (Wᵀ, b, ReLU after) per Linear, float32."""
    mods = list(seq)
    out = []
    for j, m in enumerate(mods):
        if isinstance(m, nn.Linear):
            relu = j + 1 < len(mods) and isinstance(mods[j + 1], nn.ReLU)
            out.append((m.weight.detach().numpy().T.copy(), m.bias.detach().numpy().copy(), relu))
    return out


class _NumpyNet:
    """:class:`ForecastNet`'s forward in NumPy float32, for one step's few targets: the same
    arithmetic without torch's per-op dispatch (about a fifth of the time at batch 1-10)."""

    def __init__(self, net: ForecastNet) -> None:
        self.outputs = net.cfg.outputs
        self.target, self.nb, self.st, self.head = (
            _mlp_layers(m) for m in (net.target, net.nb, net.st, net.head)
        )
        self.q_nb = (net.q_nb.weight.detach().numpy().T.copy(), net.q_nb.bias.detach().numpy().copy())
        self.q_st = (net.q_st.weight.detach().numpy().T.copy(), net.q_st.bias.detach().numpy().copy())

    @staticmethod
    def _mlp(x: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray, bool]]) -> np.ndarray:
        for w, b, relu in layers:
            x = x @ w + b
            if relu:
                np.maximum(x, 0.0, out=x)
        return x

    @staticmethod
    def _attend(q: np.ndarray, kv: np.ndarray, mask: np.ndarray) -> np.ndarray:
        scores = np.einsum("bnd,bd->bn", kv, q) * np.float32(1.0 / np.sqrt(q.shape[-1]))
        scores = np.where(mask, scores, np.float32(MASK_NEG))
        w = np.exp(scores - scores.max(-1, keepdims=True))
        w = w / w.sum(-1, keepdims=True) * mask
        return np.einsum("bn,bnd->bd", w.astype(np.float32), kv)

    def __call__(self, tgt: np.ndarray, nb: np.ndarray, nbm: np.ndarray, st: np.ndarray, stm: np.ndarray) -> np.ndarray:
        t = self._mlp(tgt, self.target)
        hn, hs = self._mlp(nb, self.nb), self._mlp(st, self.st)
        a = self._attend(t @ self.q_nb[0] + self.q_nb[1], hn, nbm)
        b = self._attend(t @ self.q_st[0] + self.q_st[1], hs, stm)
        return self._mlp(np.concatenate([t, a, b], -1), self.head).reshape(-1, self.outputs, 2)


class LearnedForecaster:
    """A trained :class:`ForecastNet` as the MPC's forecast (``MPCParams.forecast = "learned"``);
    inference runs the same weights in NumPy (:class:`_NumpyNet`)."""

    def __init__(self, net: ForecastNet) -> None:
        self.net = net.eval()
        self.cfg = net.cfg
        self._np = _NumpyNet(self.net)

    def forecast(
        self,
        tracks: TrackTable,
        ids: np.ndarray,
        pos: np.ndarray,
        vel: np.ndarray,
        radius: np.ndarray,
        horizon: int,
        dt: float,
        static_pos: np.ndarray | None = None,
        static_r: np.ndarray | None = None,
    ) -> np.ndarray:
        """(H + 1, n, 2) world positions."""
        n = pos.shape[0]
        k = np.arange(horizon + 1, dtype=np.float64)
        cv = pos[None] + k[:, None, None] * dt * vel[None]
        if n == 0:
            return cv
        sp = np.zeros((0, 2)) if static_pos is None else static_pos
        sr = np.zeros(0) if static_r is None else static_r
        tgt, nb, nbm, st, stm, frame = features(self.cfg, tracks, ids, pos, vel, sp, sr)
        out = self._np(tgt, nb, nbm, st, stm).astype(np.float64)
        delta_local = np.concatenate([np.zeros((n, 1, 2)), out], 1)  # (n, outputs + 1, 2) at the knots
        stride = self.cfg.stride
        steps = np.minimum(k, self.cfg.horizon)
        j = np.minimum(steps // stride, self.cfg.outputs - 1).astype(np.int64)  # the knot at or before
        slope = (delta_local[:, j + 1] - delta_local[:, j]) / stride
        interp = slope * (steps - j * stride)[None, :, None] + delta_local[:, j]  # (n, H + 1, 2): linear
        world = np.einsum("nkj,nij->nki", interp, frame)
        return cv + world.transpose(1, 0, 2)


def save_forecaster(net: ForecastNet, out: Path, meta: dict) -> None:
    from safetensors.torch import save_file

    out.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(out / "model.safetensors"))
    (out / "config.json").write_text(
        json.dumps({"kind": "forecaster", "config": asdict(net.cfg)} | meta, indent=1) + "\n"
    )


def load_forecaster(path: str | Path | None = None) -> LearnedForecaster:
    """The forecaster stored in ``path`` (default: the shipped one, models/forecaster)."""
    from safetensors.torch import load_file

    d = Path(path) if path else SHIPPED_FORECASTER
    cfg_file, weights = d / "config.json", d / "model.safetensors"
    if not cfg_file.is_file() or not weights.is_file():
        raise ConfigError(
            f"{d}: no forecaster here (config.json and model.safetensors): train one with "
            "`marineformer forecaster --config configs/forecaster.toml --out DIR`"
        )
    meta = json.loads(cfg_file.read_text())
    if meta.get("kind") != "forecaster":
        raise ConfigError(f"{cfg_file}: not a forecaster's config (kind={meta.get('kind')!r})")
    net = ForecastNet(ForecasterConfig(**meta["config"]).validate())
    try:
        net.load_state_dict(load_file(str(weights)))
    except RuntimeError as e:
        raise ConfigError(f"{weights}: does not match its config.json ({str(e).splitlines()[0]})") from None
    return LearnedForecaster(net)
