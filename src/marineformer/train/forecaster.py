"""``marineformer forecaster``: train the learned traffic forecaster (:mod:`marineformer.mapping.forecaster`).

    marineformer forecaster --config configs/forecaster.toml --out models/forecaster

Data: today's MPC drives scenes of training seeds (both test distributions, disjoint from every
test and validation seed); the tracks and the static map are rebuilt from its observations exactly
as a controller keeps them (:class:`~marineformer.mapping.tracks.TrackTable`,
:class:`~marineformer.mapping.statics.StaticMap`), and each tracked obstacle's true future comes
from the scene (:func:`~marineformer.baselines.oracle.obstacle_trajectories`; the obstacles ignore
the USV). Loss: the mean distance (m) between the forecast and the true positions at every
``stride`` steps up to the horizon. The last 10 % of the episodes are held out (their loss is
reported); weights as safetensors + JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from marineformer.baselines.mpc import MPCPolicy
from marineformer.baselines.oracle import obstacle_trajectories
from marineformer.config import env_config_for
from marineformer.errors import ConfigError
from marineformer.evaluation.episodes import run_episodes
from marineformer.mapping.forecaster import ForecasterConfig, ForecastNet, features, save_forecaster
from marineformer.mapping.statics import StaticMap
from marineformer.mapping.tracks import TrackTable
from marineformer.recipes import build_dataclass, load_recipe
from marineformer.sim.scenes import Scene, generate_scene, training_seed

__all__ = ["ForecasterTrainConfig", "build_dataset", "train_forecaster", "register_cli"]


@dataclass(frozen=True)
class ForecasterTrainConfig:
    episodes: int = 400  # per distribution (test-1's and test-2's), training seeds
    seed: int = 0
    steps: int = 6000  # optimiser steps
    batch: int = 512
    lr: float = 1e-3
    threads: int = 1


class _Logger(MPCPolicy):
    def __init__(self, cfg: Any, num_envs: int) -> None:
        super().__init__(cfg, num_envs)
        self.logs: dict[int, list[dict[str, np.ndarray]]] = {}
        self.slot = [-1] * num_envs

    def on_start(self, env: Any, slot: int, index: int) -> None:
        self.slot[slot] = index
        self.logs[index] = []

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        for i, k in enumerate(self.slot):
            if k >= 0:
                self.logs[k].append({key: np.array(obs[key][i]) for key in ("ego", "so", "ao", "ao_mask")})
        return super().act(obs)


def _samples(
    cfg: Any, fc: ForecasterConfig, scene: Scene, log: list[dict[str, np.ndarray]]
) -> list[np.ndarray]:
    truth = obstacle_trajectories(cfg, scene)
    tracks, statics = TrackTable(cfg), StaticMap(cfg)
    H, dt = fc.horizon, cfg.world.dt
    knots = np.arange(fc.stride, H + 1, fc.stride)
    rows: list[list[np.ndarray]] = [[] for _ in range(6)]
    for t, o in enumerate(log):
        e = o["ego"].astype(np.float64)
        statics.observe(e[0], e[1], e[7], e[8], o["so"])
        n = math.hypot(e[7], e[8])
        rot = np.array([[e[7] / n, -e[8] / n], [e[8] / n, e[7] / n]])
        a = o["ao"].astype(np.float64)[o["ao_mask"] > 0.5]
        pos = e[0:2] + a[:, 0:2] @ rot.T
        vel = a[:, 2:4] @ rot.T
        ids = tracks.update(t, pos, vel, a[:, -1])
        if pos.shape[0] == 0 or t + H >= truth.shape[0]:
            continue
        tgt, nb, nbm, st, stm, frame = features(fc, tracks, ids, pos, vel, *statics.discs())
        j = np.argmin(
            np.hypot(truth[t][None, :, 0] - pos[:, None, 0], truth[t][None, :, 1] - pos[:, None, 1]), 1
        )
        fut = truth[t + knots][:, j].transpose(1, 0, 2)  # (n, outputs, 2)
        cv = pos[:, None] + knots[None, :, None] * dt * vel[:, None]
        delta = np.einsum("nki,nij->nkj", fut - cv, frame)  # beyond constant velocity, target frame
        for r, x in zip(rows, (tgt, nb, nbm, st, stm, delta.astype(np.float32)), strict=True):
            r.append(x)
    return [np.concatenate(r) if r else np.zeros((0,)) for r in rows]


def build_dataset(
    tc: ForecasterTrainConfig, fc: ForecasterConfig
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(train, held-out) arrays: target, neighbours, their mask, statics, their mask, the targets."""
    train: list[list[np.ndarray]] = [[] for _ in range(6)]
    held: list[list[np.ndarray]] = [[] for _ in range(6)]
    for stream, name in enumerate(("test-1", "test-2")):
        cfg = env_config_for(name)
        scenes = [
            generate_scene(cfg, np.random.default_rng(training_seed(tc.seed, 1000 + stream, k)))
            for k in range(tc.episodes)
        ]
        pol = _Logger(cfg, min(32, len(scenes)))
        results = run_episodes(pol, cfg, scenes, num_envs=32, on_start=pol.on_start)
        cut = int(0.9 * len(scenes))
        for r in results:
            k, sc = r["index"], scenes[r["index"]]
            # a slot whose queue ran dry keeps acting on a dead env: only the episode's own steps
            arrs = _samples(cfg, fc, sc, pol.logs[k][: r["steps"]])
            if arrs[0].shape[0] == 0:
                continue
            for rows, x in zip(train if k < cut else held, arrs, strict=True):
                rows.append(x)
    return [np.concatenate(rows) for rows in train], [np.concatenate(rows) for rows in held]


def _loss(net: ForecastNet, arrs: list[torch.Tensor]) -> torch.Tensor:
    pred = net(*arrs[:5])
    return torch.linalg.vector_norm(pred - arrs[5], dim=-1).mean()


def train_forecaster(
    tc: ForecasterTrainConfig, fc: ForecasterConfig, out: Path, log: Any = print
) -> dict[str, Any]:
    torch.manual_seed(tc.seed)
    torch.set_num_threads(tc.threads)
    t0 = time.perf_counter()
    train, held = build_dataset(tc, fc)
    t_data = time.perf_counter() - t0
    tr = [torch.from_numpy(a) for a in train]
    ho = [torch.from_numpy(a) for a in held]
    n = tr[0].shape[0]
    log(f"forecaster: {n} training samples, {ho[0].shape[0]} held out ({t_data:.0f} s to collect)")
    net = ForecastNet(fc)
    opt = torch.optim.Adam(net.parameters(), lr=tc.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, tc.steps)
    gen = torch.Generator().manual_seed(tc.seed)
    with torch.no_grad():
        cv_loss = float(torch.linalg.vector_norm(ho[5], dim=-1).mean())  # zero correction = constant velocity
    curve = []
    for step in range(1, tc.steps + 1):
        idx = torch.randint(0, n, (tc.batch,), generator=gen)
        loss = _loss(net, [a[idx] for a in tr])
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % max(1, tc.steps // 20) == 0 or step == tc.steps:
            with torch.no_grad():
                h = float(_loss(net, ho))
            curve.append({"step": step, "train": float(loss), "held_out": h})
            log(
                f"forecaster: step {step}/{tc.steps} loss {float(loss):.3f} m, held out {h:.3f} m "
                f"(constant velocity {cv_loss:.3f} m)"
            )
    meta = {
        "train": asdict(tc),
        "samples": n,
        "held_out_samples": int(ho[0].shape[0]),
        "held_out_loss_m": curve[-1]["held_out"],
        "constant_velocity_loss_m": cv_loss,
        "curve": curve,
        "seconds": time.perf_counter() - t0,
    }
    save_forecaster(net.eval(), out, meta)
    return meta


def _cmd(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise ConfigError(f"--out {out} exists and is not empty: give a new directory (or --overwrite)")
    recipe = load_recipe(args.config) if args.config else {}
    unknown = set(recipe) - {"forecaster", "train"}
    if unknown:
        raise ConfigError(
            f"{args.config}: unknown table(s) {sorted(unknown)} (allowed: [forecaster], [train])"
        )
    fc = build_dataclass(ForecasterConfig, "forecaster", recipe.get("forecaster", {})).validate()
    tc = build_dataclass(ForecasterTrainConfig, "train", recipe.get("train", {}))
    meta = train_forecaster(tc, fc, out)
    print(
        json.dumps(
            {k: meta[k] for k in ("samples", "held_out_loss_m", "constant_velocity_loss_m", "seconds")}
        )
    )
    print(f"wrote {out}")
    return 0


def register_cli(sub: Any) -> None:
    p = sub.add_parser(
        "forecaster",
        help="train the learned traffic forecaster",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config", default=None, help="recipe (TOML: [forecaster], [train]); configs/forecaster.toml"
    )
    p.add_argument("--out", required=True, help="directory for model.safetensors + config.json")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out")
    p.set_defaults(func=_cmd)
