"""DAgger from the privileged planner: a sensor-only student imitates :mod:`marineformer.baselines.oracle`.

The oracle knows the obstacles' future, the whole current and every static
obstacle (the "privileged" teacher), or only what the student's sensors show (the
"sensor" teacher, :data:`TEACHERS`); the student (MarineFormer, GRU or MLP) sees only
the observation.
Round 0 lets the oracle drive (behaviour cloning data); later rounds let the
student drive and the oracle label the states the student reaches (Ross et al.,
2011), so the student learns to recover from its own mistakes. Every round
retrains on all data gathered so far.

Loss: squared error between the student's clipped action mean (in the
pre-scaling space where ±1 is the action limit) and the oracle's action (its Δv
as the change it makes to the speed, see ``DistillConfig.effective_labels``), on
windows of each episode's own history (the transformer's τ steps are the
window's first ``context`` steps, as in PPO's sequence minibatches).

The result is an ordinary actor-critic checkpoint (:mod:`marineformer.train.ppo`);
its critic is untrained. ``marineformer train --init DIR`` fine-tunes it with PPO.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from marineformer.algos.common.buffers import obs_to_tensor
from marineformer.algos.common.distributions import scale_action
from marineformer.algos.labelling import ChunkRunner, Stopped, make_teacher
from marineformer.baselines.oracle import OracleConfig
from marineformer.config import EnvConfig
from marineformer.errors import ConfigError
from marineformer.nn.marineformer import ActorCritic
from marineformer.spaces import obs_shapes

__all__ = [
    "LR_SCHEDULES",
    "REMOVED_OPTIONS",
    "TEACHERS",
    "DistillConfig",
    "Dataset",
    "Distiller",
    "Stopped",
    "removed_options_in_use",
    "sample_windows",
    "window_cdf",
    "teacher_oracle",
]

LR_SCHEDULES = ("constant", "cosine")
# options tried and dropped (git history has them), as older runs record them, with the value that
# left them off: DistillConfig.from_dict ignores them, removed_options_in_use names those a run used
REMOVED_OPTIONS: dict[str, Any] = {
    "student_noise": 0.0,
    "first_driver": None,
    "first_driver_rounds": 1,
    "fit_precision": "fp32",
    "mirror_prob": 0.0,
    "newest_share": 0.0,
}


def removed_options_in_use(distill_cfg: dict[str, Any]) -> list[str]:
    """``key=value`` of each removed option that a recorded ``distill`` config had on."""
    used = [f"{k}={distill_cfg[k]!r}" for k, off in REMOVED_OPTIONS.items() if distill_cfg.get(k, off) != off]
    if distill_cfg.get("first_driver") is None:  # the driver's rounds mean nothing without a driver
        used = [u for u in used if not u.startswith("first_driver_rounds=")]
    return used


@dataclass(frozen=True)
class DistillConfig:
    num_envs: int = 16  # parallel envs of the collection
    first_round_labels: int = 100_000  # round 0: the oracle drives
    round_labels: int = 50_000  # later rounds: the student drives
    rounds: int = 10  # rounds in all (round 0 included)
    grad_steps: int = 400  # gradient steps after each round
    batch: int = 64  # windows per gradient step, each from its own random place in the data
    window: int = 32  # loss steps per window, after the student's context of tau - 1 steps (0.25 s apart)
    learning_rate: float = 1e-3  # Adam learning rate of the fits
    max_grad_norm: float = 1.0  # gradient norm clipping of the fits
    # label Δv by the change it makes, clip(v + Δv, 0, v_max) − v: at full speed "+0.1" and "0" do the
    # same, and a planner returns either, which the student cannot tell apart. False in runs written
    # before the option existed (see from_dict): their data keeps the planner's own Δv.
    effective_labels: bool = True
    oracle: OracleConfig = OracleConfig(horizon=60, n_noisy=24, clearance=0.3)
    # gradient steps of round r: round_grad_steps[r], and grad_steps after its end (() : always
    # grad_steps). (0, 0, 0, 16000) gathers four rounds and fits once, on all of them
    round_grad_steps: tuple[int, ...] = ()
    # learning rate within each round's fit: "constant", or "cosine" from learning_rate down to
    # min_learning_rate over the round's steps (each round's fit restarts at learning_rate)
    lr_schedule: str = "constant"
    min_learning_rate: float = 1e-5  # the end of the cosine schedule
    # threads that run the planner (labels are the same for any count: needs oracle.per_step_seeds)
    label_threads: int = 1
    # a checkpoint every this many gradient steps inside a round's fit (0: after each round only),
    # so that a killed run resumes inside a long fit. With it, each round's draws follow from
    # (seed, round) and each such stretch of the fit from (seed, round, stretch): a run killed and
    # resumed then ends with the same weights as one never stopped (tested)
    fit_checkpoint_steps: int = 0
    # episodes of one collection chunk (0: a round's collection is one stream of num_envs slots, as in
    # runs before chunks). With n > 0 each round is collected in chunks of n episodes whose scenes and
    # seeds follow from (seed, round, chunk): the same labels in any process, each chunk saved as it
    # ends, so a killed collection resumes (algos.labelling)
    chunk_episodes: int = 0
    # processes that run the chunks (1: this one; N > 1: N Ray tasks at once, local Ray or a cluster's
    # --address); needs chunk_episodes > 0, and the labels are the same for any count
    label_workers: int = 1
    # the sensor-only MPC as the teacher ([oracle] teacher = "mpc"): its settings
    # (baselines.mpc.MPCParams), None for the planner of `oracle`
    mpc: Any = None
    # critical states in the fit: a window with a loss step whose observation shows an obstacle within
    # near_radius m (a tracked obstacle's surface or a sonar return) is drawn near_weight times as often
    # as one without (1: every window alike, the draws of runs before the option)
    near_weight: float = 1.0
    near_radius: float = 3.0
    # critical states in the collection (ReTRy, Kim et al. 2025): an episode the student ends in a
    # collision after T > restart_steps steps runs again on its scene, its first T - restart_steps
    # actions replayed unlabelled, and the student drives on from that state with the teacher labelling
    # (once per episode; 0: off; needs chunk_episodes > 0; algos.labelling.run_chunk)
    restart_steps: int = 0
    # critical states in the loss (CritiQ, the same paper): a step the student drives whose action lies
    # within agree_threshold of the teacher's label (each of Δv, Δθ in units of its limit) is stored
    # without a label (NaN): the fit's loss leaves it out, its observation stays context (0: off; needs
    # chunk_episodes > 0). The round's label counts are stored steps, these included
    agree_threshold: float = 0.0

    def validate(self) -> DistillConfig:
        for name in ("num_envs", "first_round_labels", "round_labels", "rounds", "batch", "window"):
            if getattr(self, name) < 1:
                raise ConfigError(f"distill.{name}={getattr(self, name)} is invalid: allowed >= 1")
        if any(n < 0 for n in self.round_grad_steps):
            raise ConfigError(f"distill.round_grad_steps={list(self.round_grad_steps)}: each must be >= 0")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ConfigError(
                f"distill.lr_schedule={self.lr_schedule!r} is invalid: allowed {', '.join(LR_SCHEDULES)}"
            )
        if self.lr_schedule == "cosine" and not 0 < self.min_learning_rate <= self.learning_rate:
            raise ConfigError(
                f"distill.min_learning_rate={self.min_learning_rate}: give 0 < min_learning_rate <= "
                f"learning_rate ({self.learning_rate})"
            )
        if self.label_threads < 1:
            raise ConfigError(f"distill.label_threads={self.label_threads} is invalid: allowed >= 1")
        if self.fit_checkpoint_steps < 0:
            raise ConfigError(
                f"distill.fit_checkpoint_steps={self.fit_checkpoint_steps} is invalid: allowed >= 0 "
                "(0: a checkpoint after each round only)"
            )
        if self.chunk_episodes < 0:
            raise ConfigError(
                f"distill.chunk_episodes={self.chunk_episodes} is invalid: allowed >= 0 (0: one stream)"
            )
        if isinstance(self.label_workers, bool) or self.label_workers < 1:
            raise ConfigError(f"distill.label_workers={self.label_workers!r} is invalid: allowed >= 1")
        if self.label_workers > 1 and self.chunk_episodes == 0:
            raise ConfigError(
                f"distill.label_workers={self.label_workers} needs distill.chunk_episodes > 0 (workers run "
                "a round's chunks): set chunk_episodes, e.g. 32"
            )
        if self.label_threads > 1 and self.mpc is None and not self.oracle.per_step_seeds:
            raise ConfigError(
                f"distill.label_threads={self.label_threads} needs oracle.per_step_seeds (a run started "
                "without it draws all its labels from one random stream): use one thread for this run"
            )
        if self.restart_steps < 0 or (self.restart_steps > 0 and self.chunk_episodes == 0):
            raise ConfigError(
                f"distill.restart_steps={self.restart_steps} is invalid: allowed >= 0 (0: off), and > 0 needs "
                "distill.chunk_episodes > 0 (restarts run inside a round's chunks)"
            )
        if not self.agree_threshold >= 0 or (self.agree_threshold > 0 and self.chunk_episodes == 0):
            raise ConfigError(
                f"distill.agree_threshold={self.agree_threshold} is invalid: allowed >= 0 (0: off), and > 0 "
                "needs distill.chunk_episodes > 0"
            )
        if not self.near_weight >= 1.0 or not self.near_radius > 0:
            raise ConfigError(
                f"distill.near_weight={self.near_weight} / near_radius={self.near_radius} are invalid: "
                "allowed near_weight >= 1 (1: uniform windows) and near_radius > 0"
            )
        if self.grad_steps < 0 or not self.learning_rate > 0 or not self.max_grad_norm > 0:
            raise ConfigError("distill.grad_steps >= 0, learning_rate > 0 and max_grad_norm > 0 are required")
        return self

    def grad_steps_of(self, r: int) -> int:
        """Gradient steps after round ``r`` (``round_grad_steps``, then ``grad_steps``)."""
        steps = self.round_grad_steps
        return int(steps[r]) if r < len(steps) else int(self.grad_steps)

    @property
    def teacher(self) -> str:
        """ "mpc" for the sensor-only MPC, "oracle" for the planner of :mod:`marineformer.baselines.oracle`."""
        return "oracle" if self.mpc is None else "mpc"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DistillConfig:
        """Inverse of :meth:`to_dict`. The removed options (:data:`REMOVED_OPTIONS`) an older run
        records are dropped, whatever their value: the planner and the fit settings still read
        (a resume refuses a run that had one on, see :func:`removed_options_in_use`)."""
        d = {k: v for k, v in data.items() if k not in REMOVED_OPTIONS}
        d.setdefault("effective_labels", False)  # runs written before the option
        if "round_grad_steps" in d:
            d["round_grad_steps"] = tuple(int(n) for n in d["round_grad_steps"])
        if "oracle" in d:
            o = dict(d["oracle"])
            if "noise" in o:
                o["noise"] = tuple(o["noise"])
            d["oracle"] = OracleConfig(**o)
        if d.get("mpc") is not None:
            from marineformer.baselines.mpc import MPC_BEFORE_MAPS, MPCParams

            # a run recorded before the maps' options had the MPC before the maps (they are its defaults now)
            m = MPC_BEFORE_MAPS | dict(d["mpc"])
            if "noise" in m:
                m["noise"] = tuple(m["noise"])
            d["mpc"] = MPCParams(**m)
        return cls(**d).validate()


# the planner's knowledge of the world, by teacher ([oracle] teacher = "..." of a distill recipe,
# ``--teacher``): each preset's values over DistillConfig().oracle (horizon 60, 24 noisy plans,
# 0.3 m margin); any other [oracle] key overrides the preset's value
TEACHERS: dict[str, dict[str, Any]] = {
    # everything: the dynamic obstacles' recorded future, every static obstacle, the whole current
    # (OracleConfig's defaults for what the planner knows)
    "privileged": {},
    # only what the student's sensors give (config.SensorConfig): the dynamic obstacles whose
    # surface is within the tracker's 5 m, extrapolated at constant velocity as the tracker
    # predicts them; the static obstacles within the sonar's 5 m that a beam returns from at this
    # step; the current within 2.5 m of the USV (the flow grid covers 5 m x 5 m around it), and
    # beyond that the current at the disc's nearest point. The teacher of every shipped mf-dagger
    # student since models/mf-dagger2 (docs/experiments.md; experiments/failure_analysis.py section 4)
    "sensor": {
        "sense_radius": 5.0,
        "predict": "constant_velocity",
        "static_sense_radius": 5.0,
        "static_sonar_memory": 0,
        "flow_radius": 2.5,
    },
}


# the sensor-only MPC (baselines.mpc) as the teacher: [oracle] teacher = "mpc", the table's other
# keys MPCParams fields (horizon, n_noisy, clearance, ...), over the deployed MPC's defaults
MPC_TEACHER = "mpc"


def teacher_configs(values: dict[str, Any]) -> tuple[OracleConfig, Any]:
    """A distill recipe's ``[oracle]`` table as (the planner's OracleConfig, the MPC's MPCParams or
    None): ``teacher = "mpc"`` gives the default planner and the table's keys over MPCParams (one
    ConfigError naming ``oracle.KEY``), any other teacher :func:`teacher_oracle` and None."""
    values = dict(values)
    if values.get("teacher") != MPC_TEACHER:
        return teacher_oracle(values), None
    from marineformer.baselines.mpc import MPCParams
    from marineformer.recipes import build_dataclass

    values.pop("teacher")
    shield = [k for k in values if k.startswith("shield_")]
    if shield:
        raise ConfigError(f"oracle.{shield[0]}: the MPC teacher labels; it has no shield settings")
    params: MPCParams = build_dataclass(MPCParams, "oracle", values)
    return DistillConfig().oracle, params


def teacher_oracle(values: dict[str, Any]) -> OracleConfig:
    """The planner of a distill recipe's ``[oracle]`` table: its ``teacher`` preset (:data:`TEACHERS`,
    default "privileged") with the table's other keys over it, each checked (one ConfigError naming
    ``oracle.KEY``)."""
    from marineformer.recipes import build_dataclass

    values = dict(values)
    teacher = values.pop("teacher", "privileged")
    if not isinstance(teacher, str) or teacher not in TEACHERS:
        raise ConfigError(
            f"oracle.teacher={teacher!r} is unknown: allowed {', '.join([*TEACHERS, MPC_TEACHER])}"
        )
    base = dataclasses.replace(DistillConfig().oracle, **TEACHERS[teacher])
    oracle: OracleConfig = build_dataclass(OracleConfig, "oracle", values, base=base)
    return oracle


def sample_windows(
    starts: np.ndarray,
    context_len: int,
    window: int,
    batch: int,
    rng: np.random.Generator,
    cdf: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``batch`` random windows of ``context_len`` + ``window`` consecutive stored steps, as fits draw them.

    ``starts`` marks each stored step that begins an episode. Returns the step indices (W, B), the
    episode starts inside the windows (a window's first step always starts one) and the loss mask: a
    step counts once the window has seen its episode start, or once ``context_len`` steps of context
    lie before it. Draws ``rng.integers`` once; with ``cdf`` (the cumulative weights of the window
    starts 0 .. n - W - 1, :func:`window_cdf`) ``rng.random`` once, each start drawn by its weight.
    """
    n = len(starts)
    W = context_len + window
    if cdf is None:
        first = rng.integers(0, max(1, n - W), batch)
    else:
        first = np.searchsorted(cdf, rng.random(batch) * cdf[-1], side="right").clip(0, len(cdf) - 1)
    idx = first[None, :] + np.arange(min(W, n))[:, None]  # (W, B)
    starts_w = starts[idx].copy()
    seen = np.cumsum(starts_w, 0) > 0  # an episode start at or before the step, inside the window
    starts_w[0] = True
    mask = seen | (np.arange(idx.shape[0]) >= context_len)[:, None]
    return idx, starts_w, mask


def window_cdf(near: np.ndarray, context_len: int, window: int, weight: float) -> np.ndarray:
    """Cumulative weights of the window starts 0 .. n - W - 1 (W = context_len + window) for
    :func:`sample_windows`: ``weight`` for a window with a ``near`` step among its loss steps (the
    last ``window``), 1 otherwise."""
    n, W = len(near), context_len + window
    m = max(1, n - W)
    c = np.concatenate([[0], np.cumsum(near, dtype=np.int64)])
    lo = np.arange(m) + min(context_len, max(0, n - 1))
    hi = np.minimum(np.arange(m) + W, n)
    hit = c[hi] - c[np.minimum(lo, hi)] > 0
    return np.cumsum(np.where(hit, weight, 1.0))


class Dataset:
    """Episode-contiguous store of observations, episode starts and oracle actions (pre-scaling units)."""

    def __init__(self, env_cfg: EnvConfig, capacity: int) -> None:
        self.shapes = obs_shapes(env_cfg)
        self.capacity = int(capacity)
        self.obs = {k: np.zeros((self.capacity, *s), np.float32) for k, s in self.shapes.items()}
        self.starts = np.zeros(self.capacity, np.bool_)
        self.labels = np.zeros((self.capacity, 2), np.float32)
        self.size = 0

    def add_episode(self, obs: dict[str, np.ndarray], labels: np.ndarray) -> None:
        starts = np.zeros(int(labels.shape[0]), np.bool_)
        starts[:1] = True
        self.add_block(obs, starts, labels)

    def add_block(self, obs: dict[str, np.ndarray], starts: np.ndarray, labels: np.ndarray) -> None:
        """Append steps (episode-contiguous; ``starts`` marks each episode's first step)."""
        n = min(int(labels.shape[0]), self.capacity - self.size)
        if n <= 0:
            return
        if set(obs) != set(self.obs) or any(obs[k].shape[1:] != self.obs[k].shape[1:] for k in obs):
            raise ConfigError(
                f"distillation data of shapes { {k: v.shape[1:] for k, v in obs.items()} } does not match "
                f"this env's observations { {k: v.shape[1:] for k, v in self.obs.items()} }"
            )
        s = slice(self.size, self.size + n)
        for k, v in obs.items():
            self.obs[k][s] = v[:n]
        self.starts[s] = starts[:n]
        self.starts[self.size] = True
        self.labels[s] = labels[:n]
        self.size += n

    def block(self, lo: int, hi: int) -> dict[str, np.ndarray]:
        """Steps lo..hi-1 as flat arrays (``obs.KEY``, ``starts``, ``labels``) for saving."""
        out: dict[str, np.ndarray] = {f"obs.{k}": v[lo:hi] for k, v in self.obs.items()}
        out["starts"] = self.starts[lo:hi]
        out["labels"] = self.labels[lo:hi]
        return out


class Distiller:
    """Collect with the oracle / the student, label with the oracle, fit the student."""

    def __init__(
        self,
        policy: ActorCritic,
        env: Any,
        env_cfg: EnvConfig,
        cfg: DistillConfig | None = None,
        seed: int = 0,
        device: torch.device | str = "cpu",
        compile: bool = False,
    ) -> None:
        self.device = torch.device(device)
        self.policy = policy.to(self.device)
        self.env = env
        self.env_cfg = env_cfg
        self.cfg = (cfg or DistillConfig()).validate()
        self.seed = seed
        total = self.cfg.first_round_labels + (self.cfg.rounds - 1) * self.cfg.round_labels
        # a one-stream round ends within num_envs cut episodes of its count; a chunked round within
        # its last chunk's episodes
        over = (
            self.cfg.num_envs if self.cfg.chunk_episodes == 0 else self.cfg.rounds * self.cfg.chunk_episodes
        )
        self.data = Dataset(env_cfg, total + over * env_cfg.world.max_steps)
        # fused: one kernel for all parameters (the per-tensor loop took ~4 ms of a ~90 ms CPU fit
        # step). A resumed run keeps the setting its checkpoint saved with its param groups.
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=self.cfg.learning_rate, fused=True)
        # the fit's forward and loss, through torch.compile when asked ([run] compile)
        self._loss = torch.compile(self._fit_loss, dynamic=True) if compile else self._fit_loss
        self.rng = np.random.default_rng(seed)
        space = env.single_action_space
        self.low = space.low.astype(np.float32)
        self.high = space.high.astype(np.float32)

        self.labeler = make_teacher(env.world, self.cfg, threads=self.cfg.label_threads)
        # chunked collection (cfg.chunk_episodes): the runner, the chunks of the round in progress that
        # a resume found saved, and on_chunk(result), called as each chunk of the round's data ends
        self.runner = ChunkRunner(self.cfg.label_workers)
        self.have_chunks: list[Any] = []
        self.on_chunk: Callable[[Any], None] | None = None
        self.env_steps = 0
        self.normalised = 0  # labelled steps already folded into the input normaliser
        self._near = np.zeros(0, np.bool_)  # per stored step: an obstacle within cfg.near_radius
        self._near_cdf: tuple[int, np.ndarray] | None = None  # (data size, window_cdf of it)
        self.round = 0
        self.history: list[dict[str, float]] = []
        self._episodes_started = 0
        # the round in progress once its labels are in: collection record, fit steps done, and so on
        # (what a checkpoint inside the fit saves; set by a resume to continue that fit)
        self.fit_progress: dict[str, Any] | None = None
        # a checkpoint inside a fit also when this many seconds passed since the last one (0: none)
        self.checkpoint_seconds = 0.0
        # set (by a SIGINT handler) to stop at the next safe point of a round with :class:`Stopped`
        self.stop = False
        self.progress = False  # a tqdm bar of the labelled steps on stderr while collecting

    # ------------------------------------------------------------------ collection
    def _start(self, i: int) -> None:
        self.labeler.start(i, seed=self.seed * 7_919 + self._episodes_started)
        self._episodes_started += 1

    @torch.inference_mode()
    def collect(self, labels: int, oracle_drives: bool) -> dict[str, float]:
        """Run episodes until ``labels`` steps are labelled; complete episodes only (the last may be cut).

        The oracle drives (``oracle_drives``) or the student does. With :attr:`progress`, a bar of the labelled steps on stderr; once :attr:`stop` is set, the
        next env step raises :class:`Stopped` with the data and counters as they were here.
        """
        from tqdm import tqdm

        self.policy.eval()
        at_start = (self.data.size, self.env_steps, self._episodes_started)
        who = "the planner" if oracle_drives else "the student"
        bar = tqdm(
            total=labels,
            desc=f"round {self.round}: labelled steps ({who} drives)",
            unit="step",
            leave=False,
            disable=not self.progress,
            dynamic_ncols=True,
        )
        try:
            if self.cfg.chunk_episodes > 0:
                return self._collect_chunks(labels, oracle_drives, bar)
            return self._collect(labels, oracle_drives, bar)
        except Stopped:
            self.data.size, self.env_steps, self._episodes_started = at_start
            raise
        finally:
            bar.close()

    def _collect(self, labels: int, oracle_drives: bool, bar: Any) -> dict[str, float]:
        """:meth:`collect`'s episodes, its progress on ``bar``."""
        env, E = self.env, self.env.num_envs
        bb, pol = self.policy.backbone, self.policy
        obs, _ = env.reset(seed=int(self.rng.integers(2**31)))
        for slot in range(E):
            self._start(slot)
        state = bb.initial_state(E)
        starts = torch.ones(E, dtype=torch.bool)
        ep_obs: list[list[dict[str, np.ndarray]]] = [[] for _ in range(E)]
        ep_lab: list[list[np.ndarray]] = [[] for _ in range(E)]
        got = 0
        outcomes = {"success": 0, "collision": 0, "timeout": 0}
        done_all = False
        while not done_all:
            if self.stop:
                raise Stopped
            live = env.live.copy()
            teacher = self._effective(self.labeler.act(live, obs))  # (E, 2) env units
            if oracle_drives:
                act = teacher.astype(np.float32)
            else:
                feat, state = bb.step(self._to_device(obs_to_tensor(obs)), starts.to(self.device), state)
                mean, _ = pol.heads(feat)
                act = scale_action(mean, self.low, self.high)
            u_teacher = np.clip((2.0 * (teacher - self.low) / (self.high - self.low) - 1.0), -1.0, 1.0)
            self.labeler.applied(act, live)
            for i in np.flatnonzero(live):
                ep_obs[i].append({k: v[i] for k, v in obs.items()})
                ep_lab[i].append(u_teacher[i].astype(np.float32))
            got += int(live.sum())
            bar.update(min(got, labels) - bar.n)
            obs, _, term, trunc, info = env.step(act)
            self.labeler.step_done()
            self.env_steps += int(live.sum())
            done = (term | trunc) & live
            starts = torch.as_tensor(done)
            for i in np.flatnonzero(done):
                self._flush(ep_obs, ep_lab, int(i))
                o = int(info["outcome"][i])
                outcomes[{1: "success", 2: "collision", 3: "timeout"}[o]] += 1
                if env.live[i]:
                    self._start(int(i))
            done_all = got >= labels
        for slot in range(E):  # the cut episodes are valid prefixes
            self._flush(ep_obs, ep_lab, slot)
        n_ep = max(1, sum(outcomes.values()))
        return {"labels": float(got), "episodes": float(n_ep), "success_rate": outcomes["success"] / n_ep}

    def _collect_chunks(self, labels: int, oracle_drives: bool, bar: Any) -> dict[str, float]:
        """:meth:`collect` in chunks (``cfg.chunk_episodes``, :mod:`marineformer.algos.labelling`)."""
        state = None
        if not oracle_drives:
            from marineformer.devices import cpu_state

            state = {k: v.clone() for k, v in cpu_state(self.policy).items()}
        outcomes = {"success": 0, "collision": 0, "timeout": 0, "restarts": 0, "restart_successes": 0}

        def done(res: Any, save: bool = True) -> None:
            self.data.add_block(res.obs, res.starts, res.labels)
            self.env_steps += res.size
            for k in outcomes:
                outcomes[k] += int(res.outcomes.get(k, 0))
            bar.update(min(self.data.size - start, labels) - bar.n)
            if save and self.on_chunk is not None:
                self.on_chunk(res)

        start = self.data.size
        have, self.have_chunks = self.have_chunks, []
        for res in have:  # saved before a resume
            done(res, save=False)
        self.runner.run(
            self.env_cfg,
            self.cfg,
            self.policy.cfg,
            state,
            self.seed,
            self.round,
            oracle_drives,
            labels,
            have,
            done,
            stop=lambda: self.stop,
        )
        n_ep = max(1, outcomes["success"] + outcomes["collision"] + outcomes["timeout"])
        got = self.data.size - start
        restarts = {}
        if self.cfg.restart_steps > 0:  # the restarts' own count and outcomes (not in success_rate)
            n_re = outcomes["restarts"]
            restarts = {
                "restarts": float(n_re),
                "restart_success_rate": outcomes["restart_successes"] / max(1, n_re),
            }
        return {
            "labels": float(got),
            "episodes": float(n_ep),
            "success_rate": outcomes["success"] / n_ep,
            **restarts,
            # the worker seconds of the chunks an earlier piece of the run collected (a resume reloads
            # them): this piece's collect_s does not hold them
            "resumed_chunks_s": float(sum(res.seconds for res in have)),
        }

    def _effective(self, teacher: np.ndarray) -> np.ndarray:
        """The planner's (E, 2) actions as labels: Δv as the change it makes (``cfg.effective_labels``)."""
        if self.cfg.effective_labels:
            v = self.env.world.usv_v
            teacher[:, 0] = np.clip(v + teacher[:, 0], 0.0, self.env_cfg.world.max_steer_speed) - v
        return teacher

    def _flush(
        self, ep_obs: list[list[dict[str, np.ndarray]]], ep_lab: list[list[np.ndarray]], i: int
    ) -> None:
        if not ep_lab[i]:
            return
        obs = {k: np.stack([o[k] for o in ep_obs[i]]) for k in ep_obs[i][0]}
        self.data.add_episode(obs, np.stack(ep_lab[i]))
        ep_obs[i].clear()
        ep_lab[i].clear()

    # ------------------------------------------------------------------ fitting
    def _batch(
        self, rng: np.random.Generator | None = None
    ) -> tuple[dict[str, Tensor], Tensor, Tensor, Tensor]:
        d, cfg = self.data, self.cfg
        rng = self.rng if rng is None else rng
        ctx = self.policy.backbone.context_len
        cdf = self._window_cdf(ctx) if cfg.near_weight != 1.0 else None
        idx, starts_np, mask = sample_windows(d.starts[: d.size], ctx, cfg.window, cfg.batch, rng, cdf)
        obs = self._to_device({k: torch.from_numpy(v[idx]) for k, v in d.obs.items()})
        dev = self.device
        labels = d.labels[idx]
        if cfg.agree_threshold > 0:  # steps stored without a label (CritiQ) are context only
            labelled = np.isfinite(labels).all(-1)
            mask, labels = mask & labelled, np.where(labelled[..., None], labels, 0.0).astype(np.float32)
        return (
            obs,
            torch.from_numpy(starts_np).to(dev),
            torch.from_numpy(labels).to(dev),
            torch.from_numpy(mask).to(dev),
        )

    def _window_cdf(self, ctx: int) -> np.ndarray:
        """The window starts' cumulative weights (``cfg.near_weight``) over the data so far; the stored
        steps' nearness is computed once each, the weights once per data size."""
        d, cfg = self.data, self.cfg
        if self._near_cdf is not None and self._near_cdf[0] == d.size:
            return self._near_cdf[1]
        self._near = self._near[: d.size]  # a collection dropped after an interrupt: its steps go
        have = len(self._near)
        if d.size > have:
            from marineformer.sim.sensors import nearest_obstacle_distances

            obs = {k: d.obs[k][have : d.size] for k in ("ao", "ao_mask", "so")}
            d_ao, d_so = nearest_obstacle_distances(obs, self.env_cfg.world.usv_radius)
            self._near = np.concatenate([self._near, np.minimum(d_ao, d_so) < cfg.near_radius])
        cdf = window_cdf(self._near[: d.size], ctx, cfg.window, cfg.near_weight)
        self._near_cdf = (d.size, cdf)
        return cdf

    def _to_device(self, obs: Any) -> Any:
        """Observation tensors on :attr:`device` (one host-to-device copy; nothing on the CPU)."""
        if self.device.type == "cpu":
            return obs
        return {k: v.to(self.device, non_blocking=True) for k, v in obs.items()}

    def _fit_loss(self, obs: dict[str, Tensor], starts: Tensor, y: Tensor, mask: Tensor) -> Tensor:
        """The imitation loss of one batch (the module docstring): squared error of the clipped mean."""
        pol, bb = self.policy, self.policy.backbone
        mean = pol.actor_mean(bb.sequence(obs, starts))
        clipped = mean.clamp(-1.0, 1.0)
        err = (clipped - y).square().sum(-1) + 0.01 * (mean.abs() - 1.0).clamp(min=0.0).square().sum(-1)
        m = mask.float()
        return (err * m).sum() / m.sum().clamp(min=1.0)

    def fit(
        self,
        grad_steps: int,
        start: int = 0,
        on_checkpoint: Callable[[int, float, int], None] | None = None,
    ) -> dict[str, float]:
        """Gradient steps ``start`` .. ``grad_steps``-1 of a fit (the cosine schedule spans all of them).

        With ``cfg.fit_checkpoint_steps`` = n > 0, the batches of steps [c n, (c+1) n) are drawn from
        (seed, round, c), and ``on_checkpoint(k, loss sum, steps)`` is called after every n-th step k
        (but the last) with the losses since ``start``: continuing from k gives the same steps. It is
        also called once :attr:`checkpoint_seconds` have passed since the last call (any k: with n > 0
        a resume from there gives the same steps too; with n = 0 it draws the rest anew).
        Once :attr:`stop` is set, the next step calls ``on_checkpoint`` with the steps done so far
        (any k: a resume skips the stretch's batches drawn before it) and raises :class:`Stopped`.
        """
        pol, bb = self.policy, self.policy.backbone
        pol.train()
        # the input normaliser follows the data gathered so far (frozen during the steps): each
        # labelled step is folded in once, by the first fit after it was collected
        n = self.data.size
        if n > self.normalised:
            bb.update_normalizer(
                self._to_device(
                    {k: torch.from_numpy(v[self.normalised : n]) for k, v in self.data.obs.items()}
                )
            )
            self.normalised = n
        losses: list[float] = []
        lr0, lr1 = self.cfg.learning_rate, self.cfg.min_learning_rate
        every = self.cfg.fit_checkpoint_steps
        rng = None
        last_save = time.monotonic()
        for k in range(start, grad_steps):
            if self.stop:  # between two steps: save the ones done, then stop
                if on_checkpoint is not None:
                    on_checkpoint(k, float(np.sum(losses)), len(losses))
                raise Stopped
            if every > 0 and (k == start or k % every == 0):
                rng = np.random.default_rng([self.seed, self.round, k // every])
                for _ in range(k % every):  # resumed inside a stretch: skip its batches so far
                    self._batch(rng)
            if self.cfg.lr_schedule == "cosine":
                for group in self.optimizer.param_groups:
                    group["lr"] = lr1 + 0.5 * (lr0 - lr1) * (1.0 + math.cos(math.pi * k / grad_steps))
            obs, starts, y, mask = self._batch(rng)
            loss = self._loss(obs, starts, y, mask)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(pol.parameters(), self.cfg.max_grad_norm)
            self.optimizer.step()
            losses.append(float(loss.detach()))
            if on_checkpoint is not None and k + 1 < grad_steps:
                due = every > 0 and (k + 1) % every == 0
                late = self.checkpoint_seconds > 0 and time.monotonic() - last_save >= self.checkpoint_seconds
                if due or late:
                    on_checkpoint(k + 1, float(np.sum(losses)), len(losses))
                    last_save = time.monotonic()
        pol.eval()
        return {
            "loss": float(np.mean(losses)) if losses else math.nan,
            "loss_sum": float(np.sum(losses)),
            "steps": len(losses),
        }

    def grad_steps_of(self, r: int) -> int:
        """Gradient steps after round ``r`` (``round_grad_steps``, then ``grad_steps``)."""
        return self.cfg.grad_steps_of(r)

    def run_round(self, on_fit_checkpoint: Callable[[Distiller], None] | None = None) -> dict[str, float]:
        """One DAgger round: collect (oracle drives in round 0), then fit on everything.

        ``on_fit_checkpoint(self)`` is called inside the fit every ``cfg.fit_checkpoint_steps``
        steps, with :attr:`fit_progress` up to date (what a checkpoint there must keep). A round
        whose ``fit_progress`` a resume restored skips its collection and continues the fit.
        """
        t0 = time.perf_counter()
        part = self.fit_progress
        if part is None or int(part["round"]) != self.round:
            first = self.round == 0
            n = self.cfg.first_round_labels if first else self.cfg.round_labels
            data_from = self.data.size
            if self.cfg.fit_checkpoint_steps > 0:  # as a resume reseeds them
                self.rng = np.random.default_rng([self.seed, self.round])
                self.rng.integers(2**62)  # (this draw seeded a removed option: kept, so runs draw as before)
            col = self.collect(n, oracle_drives=first)
            part = {
                "round": self.round,
                "data_from": data_from,
                "collect": col,
                "collect_s": time.perf_counter() - t0,
                "step": 0,
                "fit_s": 0.0,
                "loss_sum": 0.0,
                "loss_steps": 0,
            }
        self.fit_progress = part
        done, fit_s0 = int(part["step"]), float(part["fit_s"])
        loss0, n0 = float(part["loss_sum"]), int(part["loss_steps"])
        t1 = time.perf_counter()

        def checkpoint(k: int, loss_sum: float, n: int) -> None:
            part.update(
                step=k, fit_s=fit_s0 + time.perf_counter() - t1, loss_sum=loss0 + loss_sum, loss_steps=n0 + n
            )
            if on_fit_checkpoint is not None:
                on_fit_checkpoint(self)

        steps = self.grad_steps_of(self.round)
        fit = self.fit(steps, start=done, on_checkpoint=checkpoint)
        n_loss = n0 + int(fit["steps"])
        col = part["collect"]
        rec = {
            "round": float(self.round),
            "driver_success_rate": col["success_rate"],
            "labels": col["labels"],
            "data": float(self.data.size),
            "loss": (loss0 + fit["loss_sum"]) / n_loss if n_loss else math.nan,
            "grad_steps": float(steps),
            "collect_s": float(part["collect_s"]),
            "resumed_chunks_s": float(col.get("resumed_chunks_s", 0.0)),
            **{k: float(col[k]) for k in ("restarts", "restart_success_rate") if k in col},
            "fit_s": fit_s0 + time.perf_counter() - t1,
            "env_steps": float(self.env_steps),
            "episodes_started": float(self._episodes_started),
        }
        self.fit_progress = None
        self.history.append(rec)
        self.round += 1
        return rec

    def learn(
        self, callback: Callable[[Distiller, dict[str, float]], bool | None] | None = None
    ) -> Distiller:
        while self.round < self.cfg.rounds:
            rec = self.run_round()
            if callback is not None and callback(self, rec) is False:
                break
        return self
