"""Sequence replay for the off-policy trainers (:mod:`marineformer.algos.sac`, :mod:`~.td3`).

Whole episodes are stored contiguously in one ring of rows. An episode of T transitions takes
T + 1 rows: row t holds the observation o_t, the action u_t (pre-scaling units, ±1 the limit),
the reward r_t and whether the episode *terminated* at t; row T holds the last observation
(``info["final_obs"]``) and no transition. So the next observation of every stored transition
is the next row, in the same episode, also after a truncation (a timeout): the critic
bootstraps through truncation from Q(o_T, ·) and never through termination.

:meth:`SequenceReplay.sample` draws segments of ``context + length + n_step`` consecutive rows.
A temporal network runs once over each segment (every frame encoded once), resetting its
memory at episode starts; the loss trains every row that holds a transition and has seen its
episode start or ``context`` rows before it, as the distillation fit's windows do
(:func:`marineformer.algos.distill.sample_windows`). Padding: rows before the episode's start
inside a segment are context only; a segment's first row always starts a memory.

When the ring is full the oldest episodes are overwritten; the rows of an episode that was
partly overwritten stop holding transitions (they would lack their history).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marineformer.errors import ConfigError

__all__ = ["SequenceReplay", "Segments"]


@dataclass
class Segments:
    """A batch of segments, every array (W, B, ...) with W = context + length + n_step rows."""

    obs: dict[str, np.ndarray]
    actions: np.ndarray  # (W, B, A) pre-scaling units
    rewards: np.ndarray  # (W, B)
    terminal: np.ndarray  # (W, B) bool: the transition of this row ended the episode by termination
    has_next: np.ndarray  # (W, B) bool: the row holds a transition (its next observation is the next row)
    starts: np.ndarray  # (W, B) bool: an episode (or the segment) starts at this row
    train: np.ndarray  # (W, B) bool: rows whose loss counts
    demo: np.ndarray  # (B,) bool: the segment comes from the demonstrations


class SequenceReplay:
    """A ring of episode rows (module docstring); numpy arrays, float32 observations."""

    def __init__(self, obs_shapes: dict[str, tuple[int, ...]], action_dim: int, capacity: int) -> None:
        if capacity < 2:
            raise ConfigError(f"replay capacity={capacity} is invalid: allowed >= 2 rows")
        self.capacity = int(capacity)
        self.obs = {k: np.zeros((self.capacity, *s), np.float32) for k, s in obs_shapes.items()}
        self.actions = np.zeros((self.capacity, action_dim), np.float32)
        self.rewards = np.zeros(self.capacity, np.float32)
        self.terminal = np.zeros(self.capacity, np.bool_)
        self.has_next = np.zeros(self.capacity, np.bool_)
        self.starts = np.zeros(self.capacity, np.bool_)
        self.pos = 0  # next row to write
        self.size = 0  # rows ever filled (<= capacity)
        self.episodes = 0
        self.transitions = 0  # transitions added (including overwritten ones)

    def __len__(self) -> int:
        return int(self.has_next[: self.size].sum())

    def add_episode(
        self, obs: dict[str, np.ndarray], actions: np.ndarray, rewards: np.ndarray, terminated: bool
    ) -> None:
        """One episode: obs (T + 1, ...), the last row its final observation; actions (T, A); rewards (T,)."""
        t = int(actions.shape[0])
        rows = t + 1
        if t < 1:
            return
        if set(obs) != set(self.obs) or any(obs[k].shape != (rows, *self.obs[k].shape[1:]) for k in obs):
            raise ConfigError(
                f"episode of {t} steps with observations { {k: v.shape for k, v in obs.items()} } does not "
                f"match the replay's layout { {k: v.shape[1:] for k, v in self.obs.items()} } (+ one final row)"
            )
        if rows > self.capacity:
            raise ConfigError(f"an episode of {rows} rows does not fit a replay of {self.capacity} rows")
        if self.pos + rows > self.capacity:  # wrap: rows past pos keep older, still complete episodes
            self.pos = 0
        s = slice(self.pos, self.pos + rows)
        for k, v in obs.items():
            self.obs[k][s] = v
        self.actions[s][:t] = actions
        self.actions[self.pos + t] = 0.0
        self.rewards[s][:t] = rewards
        self.rewards[self.pos + t] = 0.0
        self.terminal[s] = False
        self.terminal[self.pos + t - 1] = bool(terminated)
        self.has_next[s] = True
        self.has_next[self.pos + t] = False
        self.starts[s] = False
        self.starts[self.pos] = True
        self.pos += rows
        self.size = max(self.size, self.pos)
        self.episodes += 1
        self.transitions += t
        # an older episode cut by this write: its rest holds no transitions up to the next start
        if self.pos < self.size and not self.starts[self.pos]:
            later = np.flatnonzero(self.starts[self.pos : self.size])
            end = self.pos + int(later[0]) if later.size else self.size
            self.has_next[self.pos : end] = False
            self.starts[self.pos] = True

    def sample(
        self, batch: int, context: int, length: int, rng: np.random.Generator, n_step: int = 1
    ) -> Segments:
        """``batch`` segments of ``context + length + n_step`` rows drawn uniformly from the filled rows."""
        w = context + length + n_step
        if self.size < w:
            raise ConfigError(f"the replay holds {self.size} rows, fewer than one segment of {w}")
        first = rng.integers(0, self.size - w + 1, batch)
        idx = first[None, :] + np.arange(w)[:, None]  # (W, B)
        starts = self.starts[idx].copy()
        seen = np.cumsum(starts, 0) > 0
        starts[0] = True
        has_next = self.has_next[idx]
        train = has_next & (seen | (np.arange(w) >= context)[:, None])
        train[context + length :] = False  # the last n_step rows only serve the targets
        return Segments(
            obs={k: v[idx] for k, v in self.obs.items()},
            actions=self.actions[idx],
            rewards=self.rewards[idx],
            terminal=self.terminal[idx],
            has_next=has_next,
            starts=starts,
            train=train,
            demo=np.zeros(batch, np.bool_),
        )

    # -- persistence (the run directory keeps the demonstrations) ----------------------------
    def state(self) -> dict[str, np.ndarray]:
        n = self.size
        out: dict[str, np.ndarray] = {f"obs.{k}": v[:n] for k, v in self.obs.items()}
        out.update(
            actions=self.actions[:n],
            rewards=self.rewards[:n],
            terminal=self.terminal[:n],
            has_next=self.has_next[:n],
            starts=self.starts[:n],
            counters=np.array([self.pos, self.size, self.episodes, self.transitions], np.int64),
        )
        return out

    def load_state(self, data: dict[str, np.ndarray]) -> None:
        pos, size, episodes, transitions = (int(x) for x in data["counters"])
        if size > self.capacity:
            raise ConfigError(f"saved replay of {size} rows does not fit a capacity of {self.capacity}")
        for k in self.obs:
            self.obs[k][:size] = data[f"obs.{k}"]
        for name in ("actions", "rewards", "terminal", "has_next", "starts"):
            getattr(self, name)[:size] = data[name]
        self.pos, self.size, self.episodes, self.transitions = pos, size, episodes, transitions


def concat_segments(parts: list[Segments]) -> Segments:
    """Join batches of segments of equal length along the batch axis."""
    if len(parts) == 1:
        return parts[0]
    return Segments(
        obs={k: np.concatenate([p.obs[k] for p in parts], 1) for k in parts[0].obs},
        actions=np.concatenate([p.actions for p in parts], 1),
        rewards=np.concatenate([p.rewards for p in parts], 1),
        terminal=np.concatenate([p.terminal for p in parts], 1),
        has_next=np.concatenate([p.has_next for p in parts], 1),
        starts=np.concatenate([p.starts for p in parts], 1),
        train=np.concatenate([p.train for p in parts], 1),
        demo=np.concatenate([p.demo for p in parts]),
    )


def n_step_targets(
    rewards: np.ndarray, terminal: np.ndarray, has_next: np.ndarray, gamma: float, n_step: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n-step returns of the rows of a segment batch (W, B): (return, bootstrap row, bootstrap discount).

    Row t sums γ^k r_{t+k} for k < n while the episode goes on, then bootstraps from the row after
    its last summed transition with γ^(k+1), or with 0 after a termination. A truncated episode's
    last row (no transition) is bootstrapped from, never summed. Rows t < W - n_step are defined.
    """
    w, b = rewards.shape
    t_len = w - n_step
    ret = np.zeros((t_len, b), np.float32)
    boot = np.zeros((t_len, b), np.int64)
    disc = np.zeros((t_len, b), np.float32)
    active = has_next[:t_len].copy()
    g = 1.0
    rows = np.arange(t_len)[:, None]
    for k in range(n_step):
        r_k, term_k, nxt = rewards[k : k + t_len], terminal[k : k + t_len], has_next[k + 1 : k + 1 + t_len]
        ret += np.where(active, g * r_k, 0.0).astype(np.float32)
        stop = active & (term_k | ~nxt | (k == n_step - 1))
        boot = np.where(stop, rows + k + 1, boot)
        disc = np.where(stop, np.where(term_k, 0.0, g * gamma), disc).astype(np.float32)
        active &= ~stop
        g *= gamma
    return ret, boot, disc
