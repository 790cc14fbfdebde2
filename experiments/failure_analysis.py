"""Where the success rate goes: the numbers behind the README's "what limits it".

    python experiments/failure_analysis.py [--episodes 500] [--out results/failure-analysis.json]

Research code kept outside the package (its results: ``results/failure-analysis.json``). Sections
6, 7 and 9 read earlier distilled students that left ``models/``; restore them from git first:
``git checkout 0e57b82 -- models/mf-dagger models/mf-dagger2 models/mf-dagger3 models/mf-dagger4``.

1. *Exposure*: a USV that stays put at its start (action Δv = −0.1 every step, so
   it never moves under its own power) on the fixed test scenes, once with the
   scene's current and once with the current switched off: how often an
   above-water obstacle, which ignores the USV (docs/spec.md §4), or the current alone
   brings about a collision within the 110 s.
2. *Current*: APF and every shipped policy on test-2 scenes with the spec's flow,
   with the vortex/source strengths the authors' code effectively uses
   ([3π, 6π], reference/PEERS.md) and with no vortices or sources, each split into
   success / static / dynamic collisions / timeouts. The policies were trained on
   the spec's flow only, so the other rows are out of distribution for them.
3. *Ceiling*: the privileged planner of :mod:`marineformer.baselines.oracle` (it knows the
   obstacles' future, the whole current and every static obstacle) on both test
   sets: how much of each set the kinematics of docs/spec.md §2 allow a controller to solve; once
   planning around every dynamic obstacle, once only around those within the
   tracker's 5 m at each step.
4. *Information*: the same planner told less and less, down to about what the
   USV's sensors show (the dynamic obstacles within 5 m predicted at constant
   velocity, the static ones within 5 m or only those a sonar beam returns from
   at that step, the current within 2.5 m or only where the USV is, no memory of
   its own past plans): how much of the ceiling is foresight, and what a student
   that imitates such a planner could reach.
5. *Labels*: on the states a teacher drives through, how far its label is from that
   of a fresh search (no memory of its past plans, other random draws) and how far
   two fresh searches are apart: the part of each label that the present state
   does not determine, which no student can learn.
6. *Hand-over*: ``models/mf-dagger`` drives, and the sensor-only planner of section 4
   takes the helm at the steps where an obstacle is near (a tracked obstacle or a
   sonar return within a distance, read from the observation): how much of the
   student's shortfall lies close to obstacles, and how much in how it got there.

7. *Imitation*: ``models/mf-dagger2`` (and ``models/mf-dagger3``, the same recipe with a wider
   student) drives and its own teacher labels every state it
   visits: how far the student's action is from the label (beside section 5's spread of
   two fresh searches, which no student can learn), near obstacles and where the teacher
   turns hard, and how many labels are one of the planner's manoeuvres (0, ±0.5, ±1).

8. *Softmin*: the sensor-only planner of section 4 acting on a softmin label
   (``OracleConfig.temperature``: the candidates' first actions averaged with weights
   exp(-(cost - best) / T)) instead of its best candidate's first action: what a teacher
   whose label is a continuous function of the state still solves.

9. *Flow grid*: ``models/mf-dagger4`` with its flow grid as sensed, with every cell set to the
   mean of the four centre cells (about the current where the USV is), and with the grid all
   zero: whether the student reads the current around it or only where it is (section 4's
   planner that knows the current only where the USV is lands where the students do).

``--sections oracle`` (etc.) reruns only those sections and keeps the others.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from marineformer.algos.distill import DistillConfig
from marineformer.baselines.oracle import OracleConfig, OracleLabeler, OraclePlanner
from marineformer.config import EnvConfig, env_config_for
from marineformer.evaluation.episodes import run_episodes, summarise
from marineformer.policies.checkpoints import load_batch_policy
from marineformer.policies.registry import BatchPolicy, make_policy
from marineformer.sim.scenes import fixed_scene
from marineformer.sim.sensors import nearest_obstacle_distances
from marineformer.sim.vector_env import MarineNavVectorEnv
from marineformer.sim.world import RUNNING, World

ROOT = Path(__file__).resolve().parents[1]


class HoldStill:
    """A batched policy that only ever slows down: the USV never moves under its own power."""

    def __init__(self, num_envs: int) -> None:
        self._act = np.tile(np.array([-0.1, 0.0], np.float32), (num_envs, 1))

    def reset(self, env_mask: np.ndarray) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self._act


def _summary(test_set: str, cfg: EnvConfig, episodes: int, policy_of: Callable[[int], BatchPolicy]) -> dict:
    scenes = [fixed_scene(test_set, k, cfg) for k in range(episodes)]
    nb = min(64, len(scenes))
    return summarise(run_episodes(policy_of(nb), cfg, scenes, num_envs=nb))


def flow_variants(test_set: str) -> dict[str, EnvConfig]:
    base = env_config_for(test_set)
    return {
        "spec flow (strengths [5π, 10π])": base,
        "authors' strengths [3π, 6π]": base.replace(flow__strength_range=(3 * math.pi, 6 * math.pi)),
        "uniform stream only (no vortices / sources)": base.replace(flow__n_vortices=0, flow__n_sources=0),
    }


def exposure(episodes: int) -> dict[str, dict]:
    print(
        "1. A USV that holds still at its start (no own motion), fraction of episodes ending in a collision"
    )
    print("| set | current | with a static obstacle | with a dynamic obstacle |")
    print("|---|---|---|---|")
    out = {}
    for ts in ("test-1", "test-2"):
        base = env_config_for(ts)
        calm = base.replace(flow__n_vortices=0, flow__n_sources=0, flow__uniform_speed=0.0)
        for label, cfg in (("spec", base), ("off", calm)):
            s = _summary(ts, cfg, episodes, HoldStill)
            e = {k: s[k] for k in ("episodes", "collision_static_rate", "collision_dynamic_rate")}
            out[f"{ts} current {label}"] = e
            print(
                f"| {ts} | {label} | {e['collision_static_rate'] * 100:.1f} % | "
                f"{e['collision_dynamic_rate'] * 100:.1f} % |"
            )
    return out


def flow(episodes: int) -> dict[str, dict]:
    methods = [("APF", "apf", None)] + [
        (
            {"mf-ppo": "MF-PPO", "ppo-gru": "PPO+GRU", "mf-dagger": "MF-DAgger"}.get(p.name, p.name),
            json.loads((p / "config.json").read_text())["method"],
            p,
        )
        for p in sorted((ROOT / "models").glob("*"))
        if (p / "config.json").exists()
    ]
    print(f"2. test-2 episodes 0..{episodes - 1} under other currents")
    print("| method | current | success | collision: static | collision: dynamic | timeout |")
    print("|---|---|---|---|---|---|")
    out = {}
    for label, method, ckpt in methods:
        for name, cfg in flow_variants("test-2").items():
            s = _summary("test-2", cfg, episodes, lambda nb: make_policy(method, cfg, nb, ckpt))  # noqa: B023
            out[f"{label} / {name}"] = s
            print(
                f"| {label} | {name} | {s['success_rate'] * 100:.1f} % | {s['collision_static_rate'] * 100:.1f} % | "
                f"{s['collision_dynamic_rate'] * 100:.1f} % | {s['timeout_rate'] * 100:.1f} % |"
            )
    return out


def oracle(episodes: int) -> dict[str, dict]:
    """The privileged planner with every obstacle in view, and seeing only the dynamic ones within 5 m now."""
    variants = {
        "all obstacles": OracleConfig(),
        "dynamic obstacles within 5 m": OracleConfig(sense_radius=5.0),
    }
    print(f"3. The privileged planner (knows the future) on episodes 0..{episodes - 1}")
    return _oracle_rows(variants, episodes, "plans around")


def _oracle_rows(variants: dict[str, OracleConfig], episodes: int, label: str) -> dict[str, dict]:
    print(f"| {label} | set | success | collision: static | collision: dynamic | timeout |")
    print("|---|---|---|---|---|---|")
    out: dict[str, dict] = {}
    for name, oc in variants.items():
        out[name] = {"config": dataclasses.asdict(oc)}
        for ts in ("test-1", "test-2"):
            cfg = env_config_for(ts)
            planner = OraclePlanner(cfg, oc)
            s = summarise([planner.run(fixed_scene(ts, k, cfg), k) for k in range(episodes)])
            out[name][ts] = s
            print(
                f"| {name} | {ts} | {s['success_rate'] * 100:.1f} % | {s['collision_static_rate'] * 100:.1f} % | "
                f"{s['collision_dynamic_rate'] * 100:.1f} % | {s['timeout_rate'] * 100:.1f} % |"
            )
    return out


def information(episodes: int) -> dict[str, dict]:
    """The planner told less and less, down to about what the USV's own sensors show."""
    seen = dict(horizon=60, n_noisy=24, clearance=0.6, sense_radius=5.0)
    told = dict(seen, predict="constant_velocity", static_sense_radius=5.0, smoothness=1.0, warm_start=False)
    variants = {
        "dynamic obstacles within 5 m, their true future; the whole current": OracleConfig(**seen),
        "+ constant-velocity predictions, static obstacles within 5 m, planned afresh each step": (
            OracleConfig(**told)
        ),
        "+ the current known within 2.5 m only (about the flow grid)": OracleConfig(**told, flow_radius=2.5),
        "+ static obstacles only while a sonar beam returns from them": OracleConfig(
            **told, flow_radius=2.5, static_sonar_memory=0
        ),
        "as two rows up, but the current known only where the USV is": OracleConfig(**told, flow_radius=0.0),
    }
    print(
        f"4. The planner told less, on episodes 0..{episodes - 1} (horizon 60, 24 noisy plans, 0.6 m margin)"
    )
    return _oracle_rows(variants, episodes, "the planner knows")


def _teacher_label_noise(oc: OracleConfig, episodes: int) -> dict[str, float]:
    cfg = env_config_for("test-2")
    lim = np.array([cfg.world.max_delta_v, cfg.world.max_delta_theta])
    fresh_cfg = dataclasses.replace(oc, warm_start=False)
    labels, d_driver, d_fresh = [], [], []
    for k in range(episodes):
        w = World(cfg, 1)
        w.load(0, fixed_scene("test-2", k, cfg))
        driver, fresh = OracleLabeler(w, oc), [OracleLabeler(w, fresh_cfg) for _ in range(2)]
        for j, lab in enumerate([driver, *fresh]):
            lab.start(0, seed=3 * k + j)
        live = np.ones(1, np.bool_)
        last = np.zeros((1, 2))
        while w.outcome[0] == RUNNING:
            a = driver.act(live)
            b = []
            for j, lab in enumerate(fresh):
                lab.forget(0)
                lab.applied(last, live)
                lab.reseed(1_000 * k + 10 * int(w.steps[0]) + j)
                b.append(lab.act(live)[0] / lim)
            u = a[0] / lim
            labels.append(u)
            d_driver.append(float(np.square(u - b[0]).sum()))
            d_fresh.append(float(np.square(b[0] - b[1]).sum()))
            w.step(a, live)
            last = a
    return {
        "steps": len(labels),
        "label_variance": float(np.var(np.array(labels), axis=0).sum()),
        "msd_label_vs_fresh": float(np.mean(d_driver)),
        "msd_fresh_vs_fresh": float(np.mean(d_fresh)),
    }


def labels(episodes: int) -> dict[str, dict]:
    """How much of a teacher's label the present state leaves open."""
    n = min(episodes, 20)
    told = dict(
        horizon=60, n_noisy=24, clearance=0.6, sense_radius=5.0, predict="constant_velocity",
        static_sense_radius=5.0, smoothness=1.0, warm_start=False, flow_radius=2.5,
    )  # fmt: skip
    teachers = {
        "models/mf-dagger's teacher": DistillConfig.from_dict(
            json.loads((ROOT / "models" / "mf-dagger" / "config.json").read_text())["distill"]
        ).oracle,
        "the sensor-level teacher (section 4, current within 2.5 m)": OracleConfig(**told),
    }
    print(f"5. Teacher labels on the states of its own drive, test-2 episodes 0..{n - 1}")
    print("(actions in units of their limits; squared differences summed over Δv and Δθ)")
    print("| teacher | steps | label variance | label vs a fresh search | fresh vs fresh |")
    print("|---|---|---|---|---|")
    out = {}
    for name, oc in teachers.items():
        r = _teacher_label_noise(oc, n)
        out[name] = {"config": dataclasses.asdict(oc), **r}
        print(
            f"| {name} | {r['steps']} | {r['label_variance']:.3f} | {r['msd_label_vs_fresh']:.3f} | "
            f"{r['msd_fresh_vs_fresh']:.3f} |"
        )
    return out


class _StudentAndPlanner:
    """A student checkpoint that drives, and the planner ``oc`` beside it (pass :meth:`on_start` to
    :func:`run_episodes`: the planner reads the simulator)."""

    def __init__(self, cfg: EnvConfig, num_envs: int, student: Path, oc: OracleConfig) -> None:
        self.student = load_batch_policy(student, num_envs=num_envs, env_cfg=cfg)
        self.cfg, self.oc, self.usv_r = cfg, oc, cfg.world.usv_radius
        self.env: MarineNavVectorEnv | None = None
        self.planner: OracleLabeler | None = None

    def on_start(self, env: MarineNavVectorEnv, slot: int, index: int) -> None:
        if self.planner is None:
            self.env, self.planner = env, OracleLabeler(env.world, self.oc)
        self.planner.start(slot, seed=index)

    def reset(self, env_mask: np.ndarray) -> None:
        self.student.reset(env_mask)


class HandOver(_StudentAndPlanner):
    """``models/mf-dagger`` drives; the planner ``oc`` takes over at the steps where an obstacle is near.

    Near, from the observation alone: a tracked obstacle's surface within ``r_ao`` m of the USV's, or a
    sonar return within ``r_so`` m. (The planner is asked only at those steps, so ``oc`` must not need
    the sonar's past: its ``static_sonar_memory`` is 0 or None.)
    """

    def __init__(self, cfg: EnvConfig, num_envs: int, oc: OracleConfig, r_ao: float, r_so: float) -> None:
        super().__init__(cfg, num_envs, ROOT / "models" / "mf-dagger", oc)
        self.r_ao, self.r_so = r_ao, r_so
        self.steps = self.handed = 0

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        assert self.env is not None and self.planner is not None, "pass on_start to run_episodes"
        live = self.env.live.copy()
        act = self.student.act(obs).astype(np.float64)
        d_ao, d_so = nearest_obstacle_distances(obs, self.usv_r)
        near = live & ((d_ao < self.r_ao) | (d_so < self.r_so))
        if near.any():
            act[near] = self.planner.act(near)[near]
        self.planner.applied(act, live)
        self.steps += int(live.sum())
        self.handed += int(near.sum())
        return act.astype(np.float32)


def _handover_run(test_set: str, episodes: int, oc: OracleConfig, r_ao: float, r_so: float) -> dict:
    cfg = env_config_for(test_set)
    n_env = min(64, episodes)
    pol = HandOver(cfg, n_env, oc, r_ao, r_so)
    scenes = [fixed_scene(test_set, k, cfg) for k in range(episodes)]
    s = summarise(run_episodes(pol, cfg, scenes, num_envs=n_env, on_start=pol.on_start))
    return {k: s[k] for k in ("episodes", "success_rate", "collision_static_rate", "collision_dynamic_rate",
                              "timeout_rate")} | {"planner_share_of_steps": pol.handed / max(1, pol.steps)}  # fmt: skip


# section 4's planner told what the sensors show (its last-but-one row): sections 6 and 8 use it
_SENSOR_LEVEL: dict = dict(
    horizon=60, n_noisy=24, clearance=0.6, sense_radius=5.0, predict="constant_velocity",
    static_sense_radius=5.0, smoothness=1.0, warm_start=False, flow_radius=2.5, static_sonar_memory=0,
)  # fmt: skip


def handover(episodes: int) -> dict[str, dict]:
    """Where the shipped student loses: the sensor-only planner takes the helm near obstacles only."""
    oc = OracleConfig(**_SENSOR_LEVEL)
    rows = {"never": (0.0, 0.0), "within 1 m": (1.0, 1.0), "within 2 m / 1.5 m": (2.0, 1.5)}
    rows |= {"within 3 m / 2.5 m": (3.0, 2.5), "whenever anything is sensed (5 m)": (5.0, 5.0)}
    print(
        "6. models/mf-dagger drives; the section-4 sensor-only planner takes over while an obstacle is near"
    )
    print(f"(a tracked obstacle's surface / a sonar return within the distances; episodes 0..{episodes - 1})")
    print("| planner takes over | set | success | collision: static | collision: dynamic | timeout | steps |")
    print("|---|---|---|---|---|---|---|")
    out: dict[str, dict] = {"planner": dataclasses.asdict(oc)}
    for name, (r_ao, r_so) in rows.items():
        out[name] = {"tracked_m": r_ao, "sonar_m": r_so}
        for ts in ("test-1", "test-2"):
            r = _handover_run(ts, episodes, oc, r_ao, r_so)
            out[name][ts] = r
            print(
                f"| {name} | {ts} | {r['success_rate'] * 100:.1f} % | {r['collision_static_rate'] * 100:.1f} % | "
                f"{r['collision_dynamic_rate'] * 100:.1f} % | {r['timeout_rate'] * 100:.1f} % | "
                f"{r['planner_share_of_steps'] * 100:.1f} % |"
            )
    return out


class Shadow(_StudentAndPlanner):
    """``student`` drives; the planner ``oc`` labels every live state.

    Actions are compared in units of their limits, Δv as the change it makes (clip(v + Δv, 0, v_max) − v,
    as ``marineformer distill`` labels it).
    """

    def __init__(self, cfg: EnvConfig, num_envs: int, student: Path, oc: OracleConfig) -> None:
        super().__init__(cfg, num_envs, student, oc)
        self.lim = np.array([cfg.world.max_delta_v, cfg.world.max_delta_theta])
        self.rows: list[np.ndarray] = []  # per state: label (2), student (2), nearest obstacle (m)

    def _scaled(self, a: np.ndarray, v: np.ndarray) -> np.ndarray:
        a = a.astype(np.float64).copy()
        a[:, 0] = np.clip(v + a[:, 0], 0.0, self.cfg.world.max_steer_speed) - v
        return np.clip(a / self.lim, -1.0, 1.0)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        assert self.env is not None and self.planner is not None, "pass on_start to run_episodes"
        live = self.env.live.copy()
        act = self.student.act(obs)
        label = self.planner.act(live)
        self.planner.applied(act.astype(np.float64), live)
        v = self.env.world.usv_v
        d_ao, d_so = nearest_obstacle_distances(obs, self.usv_r)
        rows = np.concatenate(
            [self._scaled(label, v), self._scaled(act, v), np.minimum(d_ao, d_so)[:, None]], 1
        )
        self.rows.append(rows[live])
        return act


IMITATION_STUDENTS = ("models/mf-dagger2", "models/mf-dagger3")


def imitation(episodes: int) -> dict[str, dict]:
    """How far the shipped students' actions are from their teacher's labels, on each student's own states."""
    n = min(episodes, 100)
    confs = {name: json.loads((ROOT / name / "config.json").read_text()) for name in IMITATION_STUDENTS}
    teachers = {name: DistillConfig.from_dict(c["distill"]).oracle for name, c in confs.items()}
    oc = teachers[IMITATION_STUDENTS[0]]
    assert all(t == oc for t in teachers.values()), "section 7's students must share one teacher"
    print(f"7. each student drives, its teacher labels every state (test-2 episodes 0..{n - 1})")
    print("(actions in units of their limits; squared differences summed over Δv and Δθ; section 5's")
    print("two fresh searches of this teacher differ by its 'fresh vs fresh')")
    print(
        "| student | states | share | student vs label | where the teacher turns hard: the student under half |"
    )
    print("|---|---|---|---|---|")
    cfg = env_config_for("test-2")
    n_env = min(64, n)
    scenes = [fixed_scene("test-2", k, cfg) for k in range(n)]
    out: dict[str, dict] = {"teacher": dataclasses.asdict(oc)}
    for name in IMITATION_STUDENTS:
        pol = Shadow(cfg, n_env, ROOT / name, oc)
        run_episodes(pol, cfg, scenes, num_envs=n_env, on_start=pol.on_start)
        rows = np.concatenate(pol.rows)
        label, student, near = rows[:, :2], rows[:, 2:4], rows[:, 4]
        msd = np.square(student - label).sum(1)
        hard = np.abs(label[:, 1]) > 0.75
        groups = {
            "all": np.ones(len(rows), bool),
            "an obstacle within 1.5 m": near < 1.5,
            "the teacher turns hard (|Δθ| > 0.75 of the limit)": hard,
            "neither": ~hard & (near >= 1.5),
        }
        res: dict = {"parameters": confs[name]["num_parameters"], "states": int(len(rows))}
        for g, sel in groups.items():
            under = float((np.abs(student[sel & hard, 1]) < 0.5).mean()) if (sel & hard).any() else math.nan
            res[g] = {
                "share": float(sel.mean()),
                "msd": float(msd[sel].mean()),
                "hard_turns_under_half": under,
            }
            shown = "–" if math.isnan(under) else f"{under * 100:.1f} %"
            print(f"| {name} | {g} | {sel.mean() * 100:.1f} % | {msd[sel].mean():.3f} | {shown} |")
        at = np.isclose(label[:, 1:2], np.array([[-1.0, -0.5, 0.0, 0.5, 1.0]]), atol=1e-6).any(1)
        res["labels_at_a_manoeuvre"] = float(at.mean())
        print(
            f"{name}: Δθ labels at one of 0, ±0.5, ±1 of the limit: {at.mean() * 100:.1f} % of {len(rows)} states"
        )
        out[name] = res
    return out


def softmin(episodes: int) -> dict[str, dict]:
    """The sensor-only planner of section 4 when it labels (and acts) with a softmin over its candidates."""
    variants = {f"softmin, T = {t:g}": OracleConfig(**_SENSOR_LEVEL, temperature=t) for t in (1.0, 3.0)}
    print(f"8. The section-4 sensor-only planner acting on softmin labels, episodes 0..{episodes - 1}")
    print("(its argmin label is section 4's last-but-one row)")
    return _oracle_rows(variants, episodes, "label")


class FlowGridAltered:
    """A student checkpoint whose flow grid is replaced: ``mode`` "centre" (every cell the mean of the
    four centre cells) or "zero"; "sensed" leaves it as it is."""

    def __init__(self, student: Path, cfg: EnvConfig, num_envs: int, mode: str) -> None:
        self.student = load_batch_policy(student, num_envs=num_envs, env_cfg=cfg)
        self.mode = mode

    def reset(self, env_mask: np.ndarray) -> None:
        self.student.reset(env_mask)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        cf = obs["cf"].copy()  # (E, G, G, 2)
        g = cf.shape[1] // 2
        if self.mode == "centre":
            cf[:] = cf[:, g - 1 : g + 1, g - 1 : g + 1].mean((1, 2), keepdims=True)
        elif self.mode == "zero":
            cf[:] = 0.0
        return self.student.act({**obs, "cf": cf})


FLOW_GRID_STUDENT = "models/mf-dagger4"


def _altered_rows(title: str, student: str, make: Callable[..., BatchPolicy], modes: dict[str, str],
                  episodes: int, column: str) -> dict[str, dict]:  # fmt: skip
    """One table: ``student`` wrapped by ``make(path, cfg, num_envs=, mode=)`` in each of ``modes``, both sets."""
    print(f"{title}, episodes 0..{episodes - 1}")
    print(f"| {column} | set | success | collision: static | collision: dynamic | timeout |")
    print("|---|---|---|---|---|---|")
    out: dict[str, dict] = {"student": student}
    for name, mode in modes.items():
        out[name] = {}
        for ts in ("test-1", "test-2"):
            cfg = env_config_for(ts)
            policy_of = functools.partial(make, ROOT / student, cfg, mode=mode)
            s = _summary(ts, cfg, episodes, lambda nb, make=policy_of: make(num_envs=nb))
            r = {k: s[k] for k in ("episodes", "success_rate", "collision_static_rate",
                                   "collision_dynamic_rate", "timeout_rate")}  # fmt: skip
            out[name][ts] = r
            print(
                f"| {name} | {ts} | {r['success_rate'] * 100:.1f} % | {r['collision_static_rate'] * 100:.1f} % | "
                f"{r['collision_dynamic_rate'] * 100:.1f} % | {r['timeout_rate'] * 100:.1f} % |"
            )
    return out


def flow_grid(episodes: int) -> dict[str, dict]:
    """The shipped wide student with its flow grid as sensed, flattened to the centre value, or zeroed."""
    modes = {
        "as sensed": "sensed",
        "every cell = the mean of the 4 centre cells": "centre",
        "all zero": "zero",
    }
    title = f"9. {FLOW_GRID_STUDENT} with its flow grid altered"
    return _altered_rows(title, FLOW_GRID_STUDENT, FlowGridAltered, modes, episodes, "flow grid")


SECTIONS = {
    "exposure": exposure,
    "flow": flow,
    "oracle": oracle,
    "information": information,
    "labels": labels,
    "handover": handover,
    "imitation": imitation,
    "softmin": softmin,
    "flowgrid": flow_grid,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "failure-analysis.json")
    ap.add_argument(
        "--sections",
        nargs="+",
        choices=sorted(SECTIONS),
        default=list(SECTIONS),
        help="run only these; the others are kept from --out (when it was written with the same --episodes)",
    )
    args = ap.parse_args()
    report: dict[str, object] = {"episodes": args.episodes}
    if args.out.exists():
        old = json.loads(args.out.read_text())
        if old.get("episodes") == args.episodes:
            report.update({k: v for k, v in old.items() if k in SECTIONS})
    for name in args.sections:
        report[name] = SECTIONS[name](args.episodes)
        print()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
