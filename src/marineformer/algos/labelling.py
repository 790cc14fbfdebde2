"""DAgger's collections: the teachers that label, and a round's episodes in chunks, in-process or on Ray.

A *teacher* labels every live env of a vector env at each step, with one interface
(:class:`Teacher`): ``start(i, seed)`` when slot ``i`` loads a scene, ``act(mask, obs)`` for the
label of each live slot, ``applied(actions, mask)`` with what the USVs were really given (the
smoothness cost of the next plan starts there), ``step_done()`` after the env step. Two kinds:

- the planner of :mod:`marineformer.baselines.oracle` (:class:`OracleTeacher`: "privileged" or "sensor",
  it reads the simulator's state);
- the sensor-only MPC of :mod:`marineformer.baselines.mpc` (:class:`MPCTeacher`, ``[oracle]
  teacher = "mpc"``): it plans from the observations alone, so a label is a function of what the
  student has seen.

*Chunked collection* (``DistillConfig.chunk_episodes`` = n > 0): a round's episodes are cut into
chunks of n episodes. Chunk c of round r runs its n episodes to their ends on a vector env of
``min(num_envs, n)`` slots, episode j of it on the scene drawn from (run seed, r, c, j)
(:func:`marineformer.sim.scenes.training_seed`, disjoint from every test seed), the student (or, in
round 0, the teacher) driving with one torch thread: what a chunk holds follows from the student's
weights at the round's start and those numbers only. The round takes chunks 0, 1, ... in order
until their labels reach the round's count, so the data is the same whichever process ran which
chunk and however many ran at once: :class:`ChunkRunner` runs them in this process
(``label_workers = 1``) or as Ray tasks (``label_workers = N``, local Ray or a cluster's
``--address``), and the labels are byte-identical either way. Each finished chunk is saved by the
caller, so a killed collection loses at most the chunks in flight.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from marineformer.config import EnvConfig
from marineformer.errors import ConfigError

__all__ = [
    "Stopped",
    "ChunkResult",
    "ChunkRunner",
    "ChunkSpec",
    "MPCTeacher",
    "OracleTeacher",
    "Teacher",
    "chunk_scene_seed",
    "make_teacher",
    "run_chunk",
]

_CHUNK_WORD = 0x63686B  # "chk": the scenes of chunked collections
_LABEL_WORD = 0x6C6162  # "lab": the teacher's seed of each chunked episode


class Teacher(Protocol):
    def start(self, i: int, seed: int = 0) -> None: ...
    def act(self, mask: np.ndarray, obs: dict[str, np.ndarray]) -> np.ndarray: ...
    def applied(self, actions: np.ndarray, mask: np.ndarray) -> None: ...
    def step_done(self) -> None: ...


class OracleTeacher:
    """The planner of :mod:`marineformer.baselines.oracle` (privileged or sensor-level) as a :class:`Teacher`."""

    def __init__(self, world: Any, ocfg: Any, threads: int = 1) -> None:
        from marineformer.baselines.oracle import OracleLabeler

        self.labeler = OracleLabeler(world, ocfg, threads=threads)

    def start(self, i: int, seed: int = 0) -> None:
        self.labeler.start(i, seed=seed)

    def act(self, mask: np.ndarray, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.labeler.act(mask)

    def applied(self, actions: np.ndarray, mask: np.ndarray) -> None:
        self.labeler.applied(actions, mask)

    def step_done(self) -> None:
        pass


class MPCTeacher:
    """The sensor-only MPC as a :class:`Teacher`: each label from the observations since the slot's start."""

    def __init__(self, cfg: EnvConfig, num_envs: int, params: Any) -> None:
        from marineformer.baselines.mpc import MPCPolicy

        self.mpc = MPCPolicy(cfg, num_envs, params)
        self.num_envs = num_envs

    def start(self, i: int, seed: int = 0) -> None:
        mask = np.zeros(self.num_envs, np.bool_)
        mask[i] = True
        self.mpc.reset(mask)

    def act(self, mask: np.ndarray, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.mpc.remember(obs)
        out = np.zeros((self.num_envs, 2))
        for i in np.flatnonzero(mask):
            out[i] = self.mpc.plan(obs, int(i))
        return out

    def applied(self, actions: np.ndarray, mask: np.ndarray) -> None:
        for i in np.flatnonzero(mask):
            self.mpc.applied(int(i), np.asarray(actions[i], np.float64))

    def step_done(self) -> None:
        self.mpc.step_done()


def make_teacher(world: Any, cfg: Any, threads: int = 1) -> Teacher:
    """The teacher of a :class:`~marineformer.algos.distill.DistillConfig` for ``world``'s envs."""
    if cfg.mpc is not None:
        return MPCTeacher(world.cfg, world.num_envs, cfg.mpc)
    return OracleTeacher(world, cfg.oracle, threads=threads)


def chunk_scene_seed(seed: int, rnd: int, chunk: int, j: int) -> int:
    """The scene seed of episode ``j`` of chunk ``chunk`` of round ``rnd`` (a training seed)."""
    from marineformer.sim.scenes import training_seed

    return training_seed(seed, _CHUNK_WORD, rnd, chunk, j)


def _teacher_seed(seed: int, rnd: int, chunk: int, j: int) -> int:
    from marineformer.sim.scenes import training_seed

    return training_seed(seed, _LABEL_WORD, rnd, chunk, j) % (2**31)


@dataclass(frozen=True)
class ChunkSpec:
    """One chunk of a round's collection (the module docstring)."""

    round: int
    chunk: int
    episodes: int
    teacher_drives: bool


@dataclass
class ChunkResult:
    """A chunk's labelled steps (episode-contiguous, in the order the episodes ended) and its counts."""

    spec: ChunkSpec
    obs: dict[str, np.ndarray]
    starts: np.ndarray
    labels: np.ndarray
    outcomes: dict[str, int]
    seconds: float
    # per stored episode, in order (this process's record; not saved): its index in the chunk, 1 for
    # a restart (DistillConfig.restart_steps), and the episode step its first stored step is
    episode_rows: list[tuple[int, int, int]] | None = None

    @property
    def size(self) -> int:
        return int(self.labels.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The flat arrays a run's data files hold (``obs.KEY``, ``starts``, ``labels``)."""
        out = {f"obs.{k}": v for k, v in self.obs.items()}
        out["starts"] = self.starts
        out["labels"] = self.labels
        return out

    @classmethod
    def from_arrays(
        cls, spec: ChunkSpec, arrays: dict[str, np.ndarray], outcomes: dict[str, int], seconds: float
    ) -> ChunkResult:
        obs = {k[4:]: v for k, v in arrays.items() if k.startswith("obs.")}
        return cls(spec, obs, arrays["starts"], arrays["labels"], dict(outcomes), float(seconds))


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@torch.inference_mode()
def run_chunk(
    env_cfg: EnvConfig,
    dcfg: Any,
    net_cfg: Any,
    state: dict[str, torch.Tensor] | None,
    seed: int,
    spec: ChunkSpec,
    label_threads: int = 1,
) -> ChunkResult:
    """Run one chunk (the module docstring): its episodes to their ends, every step labelled.

    ``state``: the student's weights (CPU tensors; None when the teacher drives). The student's
    forward runs on one torch thread, so the result is the same in any process.
    """
    import time

    from marineformer.algos.common.buffers import obs_to_tensor
    from marineformer.algos.common.distributions import scale_action
    from marineformer.nn.marineformer import build_actor_critic
    from marineformer.sim.scenes import generate_scene
    from marineformer.sim.vector_env import MarineNavVectorEnv

    t0 = time.perf_counter()
    n_slots = min(int(dcfg.num_envs), spec.episodes)
    handed = [0]
    episode_of = np.full(n_slots, -1, np.int64)
    # restarts (dcfg.restart_steps = k > 0, ReTRy): an episode of this chunk that ends in a collision
    # after T > k steps runs again on its scene, its first T - k actions replayed unlabelled, then the
    # student drives from that state (its memory reset there) with the teacher labelling, to the end
    k_back = int(getattr(dcfg, "restart_steps", 0))
    # CritiQ (dcfg.agree_threshold > 0): a student step within this of the teacher's label is stored unlabelled
    agree = float(getattr(dcfg, "agree_threshold", 0.0))
    scene_of: list[Any] = [None] * n_slots
    acts_log: list[list[np.ndarray]] = [[] for _ in range(n_slots)]
    replay: list[np.ndarray | None] = [None] * n_slots
    rpos = np.zeros(n_slots, np.int64)
    is_restart = np.zeros(n_slots, np.bool_)

    def source(i: int) -> Any:
        if (
            k_back > 0
            and scene_of[i] is not None
            and not is_restart[i]
            and int(env.world.outcome[i]) == 2  # the episode just ended in a collision
            and len(acts_log[i]) > k_back
        ):
            replay[i], rpos[i], is_restart[i] = np.stack(acts_log[i][: len(acts_log[i]) - k_back]), 0, True
            acts_log[i] = []
            return scene_of[i]
        is_restart[i], replay[i] = False, None
        acts_log[i] = []
        j = handed[0]
        if j >= spec.episodes:
            return None
        handed[0] += 1
        episode_of[i] = j
        rng = np.random.default_rng(chunk_scene_seed(seed, spec.round, spec.chunk, j))
        scene_of[i] = generate_scene(env_cfg, rng)
        return scene_of[i]

    env = MarineNavVectorEnv(env_cfg, n_slots, scene_source=source)
    teacher = make_teacher(env.world, dcfg, threads=label_threads)
    policy = None
    if not spec.teacher_drives:
        if state is None:
            raise ConfigError(
                f"chunk {spec.chunk} of round {spec.round}: the student drives, give its weights"
            )
        policy = build_actor_critic(net_cfg, env_cfg, seed=0)
        policy.load_state_dict(state)
        policy.eval()
    from marineformer.spaces import action_space

    space = action_space(env_cfg)
    low, high = space.low.astype(np.float32), space.high.astype(np.float32)
    vmax = env_cfg.world.max_steer_speed
    ep_obs: list[list[dict[str, np.ndarray]]] = [[] for _ in range(n_slots)]
    ep_lab: list[list[np.ndarray]] = [[] for _ in range(n_slots)]
    done_obs: list[dict[str, np.ndarray]] = []
    done_lab: list[np.ndarray] = []
    outcomes = {"success": 0, "collision": 0, "timeout": 0}
    if k_back > 0:
        outcomes |= {"restarts": 0, "restart_successes": 0}
    episode_rows: list[tuple[int, int, int]] = []  # per stored episode: j, restart (0/1), its first step
    row_of: list[tuple[int, int, int]] = [(0, 0, 0)] * n_slots  # the row of the episode each slot stores

    def started(slots: np.ndarray) -> None:
        for i in slots:
            j = int(episode_of[i]) + (spec.episodes if is_restart[i] else 0)  # a restart's own seed
            teacher.start(int(i), seed=_teacher_seed(seed, spec.round, spec.chunk, j))

    with _torch_threads(1):
        obs, _ = env.reset()
        started(np.flatnonzero(env.live))
        memory = policy.backbone.initial_state(n_slots) if policy is not None else None
        starts = torch.ones(n_slots, dtype=torch.bool)
        while env.live.any():
            live = env.live.copy()
            replaying = np.array([r is not None and rpos[i] < len(r) for i, r in enumerate(replay)], np.bool_)
            labelled = live & ~replaying
            label = teacher.act(labelled, obs)  # every live step unless a restart replays it
            if dcfg.effective_labels:
                v = env.world.usv_v
                label[:, 0] = np.clip(v + label[:, 0], 0.0, vmax) - v
            if policy is None or memory is None:
                act = label.astype(np.float32)
            else:
                feat, memory = policy.backbone.step(obs_to_tensor(obs), starts, memory)
                mean, _ = policy.heads(feat)
                act = scale_action(mean, low, high)
            for i in np.flatnonzero(replaying):
                act[i] = replay[i][rpos[i]]  # type: ignore[index]
                rpos[i] += 1
            u = np.clip(2.0 * (label - low) / (high - low) - 1.0, -1.0, 1.0).astype(np.float32)
            if agree > 0 and policy is not None:  # CritiQ: where the student acts as the teacher would,
                student = mean.clamp(-1.0, 1.0).numpy()  # the step is stored without a label
                u[np.abs(u - student).max(-1) <= agree] = np.nan
            teacher.applied(act, live)
            for i in np.flatnonzero(labelled):
                if not ep_lab[i]:
                    row_of[i] = (int(episode_of[i]), int(is_restart[i]), len(acts_log[i]))
                ep_obs[i].append({k: v[i] for k, v in obs.items()})
                ep_lab[i].append(u[i])
            if k_back > 0:
                for i in np.flatnonzero(live):
                    acts_log[i].append(np.array(act[i], np.float32))
            # a slot that ends its episode in this step loads the next one (or its restart) inside
            # env.step, which sets is_restart for that one: the episode that ended is counted by this
            was_restart = is_restart.copy()
            obs, _, term, trunc, info = env.step(act)
            teacher.step_done()
            done = (term | trunc) & live
            # the student's memory starts afresh with each episode and where a restart's replay ends
            ends = np.array([r is not None and rpos[i] == len(r) for i, r in enumerate(replay)], np.bool_)
            starts = torch.as_tensor(done | (ends & replaying & ~done))
            for i in np.flatnonzero(done):
                o = {1: "success", 2: "collision", 3: "timeout"}[int(info["outcome"][i])]
                restarted_here = bool(was_restart[i])
                if ep_lab[i]:
                    done_obs.append({k: np.stack([x[k] for x in ep_obs[i]]) for k in ep_obs[i][0]})
                    done_lab.append(np.stack(ep_lab[i]))
                    episode_rows.append(row_of[i])
                ep_obs[i].clear()
                ep_lab[i].clear()
                if restarted_here:
                    outcomes["restarts"] += 1
                    outcomes["restart_successes"] += int(o == "success")
                else:
                    outcomes[o] += 1
            started(np.flatnonzero(done & env.live))  # a slot that loaded its next episode (or a restart)
    keys = list(done_obs[0]) if done_obs else []
    lengths = [len(lab) for lab in done_lab]
    starts_arr = np.zeros(sum(lengths), np.bool_)
    starts_arr[np.cumsum([0, *lengths[:-1]]).astype(np.int64)] = bool(lengths)
    return ChunkResult(
        spec,
        {k: np.concatenate([o[k] for o in done_obs]) for k in keys},
        starts_arr,
        np.concatenate(done_lab) if done_lab else np.zeros((0, 2), np.float32),
        outcomes,
        time.perf_counter() - t0,
        episode_rows,
    )


def _chunk_task(payload: dict[str, Any], spec: ChunkSpec) -> ChunkResult:
    """:func:`run_chunk` in a Ray worker, from a payload of plain dicts and CPU tensors (and the
    distill config's class, which Ray sends by name)."""
    from marineformer.nn.config import NetworkConfig

    return run_chunk(
        EnvConfig.from_dict(payload["env"]),
        payload["distill_type"].from_dict(payload["distill"]),
        NetworkConfig.from_dict(payload["network"]),
        payload["state"],
        int(payload["seed"]),
        spec,
    )


class ChunkRunner:
    """Runs a round's chunks 0, 1, ... until their labels reach a count; in-process or on Ray workers.

    ``done(result)`` is called for each chunk of the round's data, in chunk order (the caller saves
    it); chunks finished before a resume are handed in as ``have`` and not run again.
    """

    def __init__(self, workers: int = 1, address: str | None = None) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"distill.label_workers={workers!r} is invalid: allowed an integer >= 1")
        self.workers = workers
        self.address = address
        self._ray: Any = None
        self._task: Any = None

    def _start_ray(self) -> Any:
        if self._ray is not None:
            return self._ray
        try:
            import ray
        except ImportError as exc:
            raise ConfigError(
                f"distill.label_workers={self.workers} needs Ray: pip install 'marineformer[sweep]'"
            ) from exc
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {
                "include_dashboard": False,
                "log_to_driver": False,
                "logging_level": logging.WARNING,
            }
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(num_cpus=self.workers, **kwargs)
        self._ray = ray
        self._task = ray.remote(num_cpus=1)(_chunk_task)
        return ray

    def close(self) -> None:
        if self._ray is not None and self._ray.is_initialized():
            self._ray.shutdown()
        self._ray = None

    def run(
        self,
        env_cfg: EnvConfig,
        dcfg: Any,
        net_cfg: Any,
        state: dict[str, torch.Tensor] | None,
        seed: int,
        rnd: int,
        teacher_drives: bool,
        labels: int,
        have: list[ChunkResult],
        done: Callable[[ChunkResult], None],
        stop: Callable[[], bool] = lambda: False,
    ) -> list[ChunkResult]:
        """The round's chunks (the first ``have`` given), in order, until their labels reach ``labels``.

        ``stop()`` is polled between chunks; when true, the chunks finished so far (in order) are
        kept and :class:`Stopped` is raised.
        """
        n = int(dcfg.chunk_episodes)
        spec_of = lambda c: ChunkSpec(rnd, c, n, teacher_drives)  # noqa: E731
        out = list(have)
        got = sum(r.size for r in out)
        nxt = len(out)
        if got >= labels:
            return out
        if self.workers == 1:
            while got < labels:
                if stop():
                    raise Stopped
                res = run_chunk(env_cfg, dcfg, net_cfg, state, seed, spec_of(nxt), int(dcfg.label_threads))
                done(res)
                out.append(res)
                got += res.size
                nxt += 1
            return out
        ray = self._start_ray()
        payload = ray.put(
            {
                "env": env_cfg.to_dict(),
                "distill": dcfg.to_dict(),
                "distill_type": type(dcfg),
                "network": net_cfg.to_dict(),
                "state": state,
                "seed": seed,
            }
        )
        pending: dict[Any, int] = {}
        ready: dict[int, ChunkResult] = {}
        try:
            while got < labels:
                # keep every worker busy with the next chunks in order (the last few may go unused)
                while len(pending) < self.workers:
                    pending[self._task.remote(payload, spec_of(nxt))] = nxt
                    nxt += 1
                finished, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in finished:
                    c = pending.pop(ref)
                    ready[c] = ray.get(ref)
                while len(out) in ready and got < labels:
                    res = ready.pop(len(out))
                    done(res)
                    out.append(res)
                    got += res.size
                if stop() and got < labels:
                    raise Stopped
        finally:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
        return out


class Stopped(KeyboardInterrupt):
    """A Ctrl-C that :attr:`Distiller.stop` deferred, raised at the next safe point of a round.

    :meth:`Distiller.collect` raises it between env steps, with the run's counters and data as at
    the collection's start (a collection cannot be saved midway); :meth:`Distiller.fit` between
    gradient steps, after ``on_checkpoint`` has saved the steps done. ``detail``: what was saved,
    set by whoever saved the run (:func:`marineformer.train.distill.distill`).
    """

    detail = ""
