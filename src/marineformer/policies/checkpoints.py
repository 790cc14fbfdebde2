"""Load a trained policy from a checkpoint directory and act with it.

A checkpoint directory (written by ``marineformer train``, see
:mod:`marineformer.train.ppo`) holds ``config.json`` (network, env and algorithm
configs, observation shapes) and ``model.safetensors`` (weights and the input
normaliser's running statistics). Nothing in it can execute code. A run directory
with a ``latest.json`` pointer resolves to its newest checkpoint.

* :func:`load_policy` -> :class:`LoadedPolicy`: one env, unbatched observations,
  keeps its own temporal history (``reset()`` at every episode start).
* :func:`load_batch_policy` -> :class:`MarineBatchPolicy`: the
  :class:`marineformer.policies.registry.BatchPolicy` used by evaluation and the ROS node.

Both refuse, with :class:`marineformer.errors.CheckpointError`, a checkpoint whose
config or tensor shapes do not match the network or the env it is used with.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from marineformer.algos.common.buffers import obs_to_tensor
from marineformer.algos.common.distributions import scale_action
from marineformer.config import EnvConfig, SensorConfig
from marineformer.errors import CheckpointError, ConfigError, ObservationError
from marineformer.nn.marineformer import ActorCritic, NetworkConfig, build_actor_critic
from marineformer.spaces import MEMORY_KEYS, OBS_KEYS, action_space, obs_shapes

__all__ = [
    "env_layout",
    "KEEP_CHECKPOINTS",
    "atomic_write_text",
    "save_tensors",
    "write_checkpoint",
    "CHECKPOINT_FORMAT",
    "Checkpoint",
    "LoadedPolicy",
    "MarineBatchPolicy",
    "load_batch_policy",
    "load_policy",
    "read_checkpoint",
    "resolve_checkpoint",
    "check_obs_layout",
    "memory_env_config",
]

CHECKPOINT_FORMAT = "marineformer-checkpoint/1"
# the sensor settings that define the memory features (sensors.memory and memory_*)
_MEMORY_FIELDS = tuple(f.name for f in dataclasses.fields(SensorConfig) if f.name.startswith("memory"))
# the arithmetic a loaded policy's network runs in (MarineBatchPolicy.set_precision)
PRECISIONS = {"float32": torch.float32, "float64": torch.float64}


@dataclass(frozen=True)
class Checkpoint:
    """The parsed contents of one checkpoint directory."""

    path: Path
    config: dict[str, Any]
    net_cfg: NetworkConfig
    env_cfg: EnvConfig
    model: dict[str, torch.Tensor]


def resolve_checkpoint(path: Path | str) -> Path:
    """A checkpoint directory, or a run directory whose ``latest.json`` names one."""
    p = Path(path)
    if (p / "config.json").is_file():
        return p
    latest = p / "latest.json"
    if latest.is_file():
        try:
            rel = json.loads(latest.read_text())["checkpoint"]
        except (ValueError, KeyError) as exc:
            raise CheckpointError(
                f"{latest} is malformed ({exc}); delete it to fall back to a checkpoint"
            ) from exc
        target = p / rel
        if (target / "config.json").is_file():
            return target
        raise CheckpointError(f"{latest} points to {target}, which has no config.json")
    if not p.exists():
        raise CheckpointError(f"checkpoint path {p} does not exist")
    raise CheckpointError(
        f"{p} is neither a checkpoint directory (config.json + model.safetensors) nor a run "
        "directory with latest.json: pass the --out directory of `marineformer train` or one of "
        "its checkpoints/step-* directories"
    )


def read_checkpoint(path: Path | str) -> Checkpoint:
    """Parse config.json and load model.safetensors; malformed content raises CheckpointError."""
    ckpt_dir = resolve_checkpoint(path)
    try:
        config = json.loads((ckpt_dir / "config.json").read_text())
    except ValueError as exc:
        raise CheckpointError(f"{ckpt_dir / 'config.json'} is not valid JSON: {exc}") from exc
    if config.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{ckpt_dir / 'config.json'} has format {config.get('format')!r}, expected "
            f"{CHECKPOINT_FORMAT!r}: it was not written by this version of `marineformer train`"
        )
    try:
        net_cfg = NetworkConfig.from_dict(config["network"])
        env_cfg = EnvConfig.from_dict(config["env"])
    except KeyError as exc:
        raise CheckpointError(f"{ckpt_dir / 'config.json'} lacks the {exc} section") from exc
    except (ConfigError, TypeError) as exc:
        raise CheckpointError(f"{ckpt_dir / 'config.json'} holds an invalid config: {exc}") from exc
    model_file = ckpt_dir / "model.safetensors"
    if not model_file.is_file():
        raise CheckpointError(f"{model_file} is missing: the checkpoint is incomplete")
    try:
        model = load_file(str(model_file))
    except (SafetensorError, OSError) as exc:
        raise CheckpointError(f"{model_file} cannot be read as safetensors: {exc}") from exc
    return Checkpoint(ckpt_dir, config, net_cfg, env_cfg, model)


def check_obs_layout(ckpt: Checkpoint, env_cfg: EnvConfig) -> None:
    """CheckpointError unless ``env_cfg`` makes the observations the checkpoint was trained on: the same
    keys (the memory features too) with the same shapes."""
    trained = {k: tuple(v) for k, v in ckpt.config.get("obs_shapes", {}).items()}
    wanted = obs_shapes(env_cfg)
    for key in OBS_KEYS:
        if key not in trained:
            raise CheckpointError(f"{ckpt.path / 'config.json'}: obs_shapes lacks {key!r}")
    if set(trained) != set(wanted):
        memory = ckpt.env_cfg.sensors.memory
        raise CheckpointError(
            f"the checkpoint {ckpt.path} was trained {'with' if memory else 'without'} the memory features "
            f"(observation keys {sorted(trained)}), this env gives {sorted(wanted)}: evaluate with "
            f"sensors.memory={'true' if memory else 'false'} (config.json 'env.sensors', memory_env_config)"
        )
    if wanted.keys() & set(MEMORY_KEYS):  # the same shapes could come from other extents, ranges, horizons
        differ = [n for n in _MEMORY_FIELDS if getattr(ckpt.env_cfg.sensors, n) != getattr(env_cfg.sensors, n)]
        if differ:
            raise CheckpointError(
                f"the checkpoint {ckpt.path} was trained with other memory features ({', '.join(differ)}): "
                "evaluate with its config.json 'env.sensors' (memory_env_config)"
            )
    for key in wanted:
        if trained[key] != wanted[key]:
            raise CheckpointError(
                f"observation {key!r} has shape {wanted[key]} in this env but {trained[key]} in the "
                f"checkpoint {ckpt.path}: evaluate with the sensor config it was trained with "
                "(config.json 'env.sensors') or retrain"
            )


def memory_env_config(env_cfg: EnvConfig, path: Path | str) -> EnvConfig:
    """``env_cfg`` with the memory-feature settings (``sensors.memory*``) of the checkpoint at ``path``:
    the env computes the ``mem_*`` features a policy reads, so it must compute them as in training."""
    sensors = read_checkpoint(path).env_cfg.sensors
    kept = {n: getattr(sensors, n) for n in _MEMORY_FIELDS}
    return env_cfg.replace(sensors=dataclasses.replace(env_cfg.sensors, **kept)).validate()


def build_from_checkpoint(ckpt: Checkpoint) -> ActorCritic:
    """The network of the checkpoint's config, with its weights; shapes are checked key by key."""
    net = build_actor_critic(ckpt.net_cfg, ckpt.env_cfg, seed=0)
    expected = net.state_dict()
    missing = sorted(set(expected) - set(ckpt.model))
    unexpected = sorted(set(ckpt.model) - set(expected))
    if missing or unexpected:
        raise CheckpointError(
            f"{ckpt.path / 'model.safetensors'} does not match the network of its config.json "
            f"(arch={ckpt.net_cfg.arch!r}): missing tensors {missing[:5]}, unexpected tensors "
            f"{unexpected[:5]}; the config and weights come from different runs — re-export both"
        )
    for key, ref in expected.items():
        got = ckpt.model[key]
        if tuple(got.shape) != tuple(ref.shape):
            raise CheckpointError(
                f"tensor {key!r} in {ckpt.path / 'model.safetensors'} has shape {tuple(got.shape)}, but "
                f"the network of config.json needs {tuple(ref.shape)}: the weights were trained with "
                "other widths/sizes than config.json says — use the config.json written with them"
            )
    net.load_state_dict({k: v.to(expected[k].dtype) for k, v in ckpt.model.items()})
    net.eval()
    return net


class MarineBatchPolicy:
    """:class:`marineformer.policies.registry.BatchPolicy` over an :class:`ActorCritic`.

    Deterministic by default (the Gaussian mean, clipped to the action limits). Keeps
    the per-env streaming memory; ``reset(mask)`` makes the next ``act`` start a new
    episode for those envs.
    """

    def __init__(
        self,
        net: ActorCritic,
        env_cfg: EnvConfig,
        num_envs: int,
        deterministic: bool = True,
        seed: int = 0,
        precision: str = "float32",
        device: torch.device | str = "cpu",
    ) -> None:
        self.device = torch.device(device)
        self.net = net.eval().to(self.device)
        self.env_cfg = env_cfg
        self.num_envs = num_envs
        self.deterministic = deterministic
        space = action_space(env_cfg)
        self.low, self.high = space.low.astype(np.float32), space.high.astype(np.float32)
        self.generator = torch.Generator().manual_seed(seed)
        self._traced: Any = None
        self.set_precision(precision)

    def trace(self) -> MarineBatchPolicy:
        """Act with a traced forward from now on (:mod:`marineformer.nn.traced`: the same actions up to
        float rounding, checked when traced, about 2.5x faster at batch 1). Deterministic float32
        policies only; a network whose trace does not check out raises TraceError."""
        from marineformer.nn.traced import trace_step

        if not self.deterministic or self.dtype != torch.float32:
            raise ConfigError("a traced forward acts deterministically in float32 only")
        if self.device.type != "cpu":
            raise ConfigError("a traced forward runs on the CPU (the ROS node's); use the eager one on a GPU")
        self._traced = trace_step(self.net, self.env_cfg, self.num_envs)
        return self

    @property
    def traced(self) -> bool:
        return self._traced is not None

    def set_device(self, device: torch.device | str) -> None:
        """Run the network on ``device`` from a fresh memory on (the actions come back as numpy)."""
        self.device = torch.device(device)
        if self.device.type != "cpu":
            self._traced = None
        self.net.to(self.device)
        self.set_precision(next(k for k, v in PRECISIONS.items() if v == self.dtype))

    def set_precision(self, precision: str) -> None:
        """Run the network in ``precision`` ("float32", "float64") from a fresh memory on.

        float32 rollouts depend, by a point or so of success rate over 500 episodes, on which CPU
        kernels torch picks (AVX2, AVX-512, AMX: the last bits of an action differ and a closed loop
        amplifies them); in float64 those differences stay below the float32 actions' rounding.
        """
        if precision not in PRECISIONS:
            raise ConfigError(f"precision={precision!r} is invalid: allowed {', '.join(PRECISIONS)}")
        self.dtype = PRECISIONS[precision]
        if self.dtype != torch.float32:
            self._traced = None  # traced in float32
        self.net.to(self.dtype)
        state = self.net.backbone.initial_state(self.num_envs)
        self._state = type(state)(*(t.to(self.dtype) if t.is_floating_point() else t for t in state))
        self._starts = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)

    def reset(self, env_mask: np.ndarray | None = None) -> None:
        mask = np.ones(self.num_envs, bool) if env_mask is None else np.asarray(env_mask, bool)
        self._starts = self._starts | torch.as_tensor(mask, device=self.device)

    def check_observation(self, obs: dict[str, np.ndarray]) -> None:
        """ObservationError naming the field when ``obs`` is not a batch of this env's observations."""
        for key, shape in obs_shapes(self.env_cfg).items():
            if key not in obs:
                raise ObservationError(
                    f"observation lacks {key!r}: give the keys {', '.join(obs_shapes(self.env_cfg))}"
                )
            got = np.shape(obs[key])
            if tuple(got) != (self.num_envs, *shape):
                raise ObservationError(
                    f"observation[{key!r}] has shape {tuple(got)}, expected {(self.num_envs, *shape)} "
                    f"({self.num_envs} envs of {shape}; marineformer.spaces)"
                )
            if not np.isfinite(obs[key]).all():
                raise ObservationError(f"observation[{key!r}] holds NaN or inf")

    @torch.inference_mode()
    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        self.check_observation(obs)
        o = obs_to_tensor(obs)
        assert isinstance(o, dict)
        if self.device.type != "cpu":  # one host-to-device copy per step
            o = {k: v.to(self.device, non_blocking=True) for k, v in o.items()}
        if self.dtype != torch.float32:  # the float32 observation, computed in float64 from here on
            o = {k: v.to(self.dtype) for k, v in o.items()}
        if o["ego"].shape[0] != self.num_envs:
            raise ConfigError(f"expected a batch of {self.num_envs} observations, got {o['ego'].shape[0]}")
        if self._traced is not None:
            mean, self._state = self._traced(o, self._starts, self._state)
        else:
            feat, self._state = self.net.backbone.step(o, self._starts, self._state)
            mean, _ = self.net.heads(feat)
        self._starts = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        if not self.deterministic:  # the noise drawn on the CPU: the same draws on any device
            noise = torch.randn(mean.shape, generator=self.generator).to(self.device, mean.dtype)
            mean = mean + self.net.log_std.exp() * noise
        return scale_action(mean, self.low, self.high)


class LoadedPolicy:
    """One env: ``reset()`` at every episode start, ``act(obs)`` with unbatched arrays -> (2,)."""

    def __init__(self, batch: MarineBatchPolicy) -> None:
        self.batch = batch
        self.config = batch.net.cfg

    def reset(self) -> None:
        self.batch.reset(np.ones(1, bool))

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return self.batch.act({k: np.asarray(v, np.float32)[None] for k, v in observation.items()})[0]


def load_batch_policy(
    path: Path | str,
    num_envs: int = 1,
    env_cfg: EnvConfig | None = None,
    expect_arch: str | None = None,
    deterministic: bool = True,
    precision: str = "float32",
    device: torch.device | str = "cpu",
) -> MarineBatchPolicy:
    """Batched policy from a checkpoint (or run) directory.

    ``env_cfg``: the env it will act in (default: the training env); its observation
    layout must match the checkpoint's. ``expect_arch``: refuse another architecture.
    ``device``: where the network runs (checkpoints hold CPU tensors and load on any device).
    """
    ckpt = read_checkpoint(path)
    if expect_arch is not None and ckpt.net_cfg.arch != expect_arch:
        raise CheckpointError(
            f"checkpoint {ckpt.path} holds a {ckpt.net_cfg.arch!r} network, not {expect_arch!r}: "
            "use the method trained with that --arch (mf-ppo = marineformer, ppo-gru = gru, "
            "mlp-ppo = mlp)"
        )
    env_cfg = env_cfg or ckpt.env_cfg
    check_obs_layout(ckpt, env_cfg)
    return MarineBatchPolicy(
        build_from_checkpoint(ckpt), env_cfg, num_envs, deterministic, precision=precision, device=device
    )


def load_policy(
    path: Path | str, env_cfg: EnvConfig | None = None, deterministic: bool = True
) -> LoadedPolicy:
    """Single-env policy from a checkpoint (or run) directory, or ``"default"`` for the default
    shipped policy (:data:`marineformer.policies.catalog.DEFAULT_POLICY`); see :func:`load_batch_policy`."""
    if str(path) == "default":
        from marineformer.policies.catalog import DEFAULT_POLICY, MODELS_DIR

        path = MODELS_DIR / DEFAULT_POLICY
    return LoadedPolicy(load_batch_policy(path, 1, env_cfg, deterministic=deterministic))


KEEP_CHECKPOINTS = 2


def atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    save_file({k: v.detach().contiguous().cpu() for k, v in tensors.items()}, str(path))


def env_layout(env_cfg: EnvConfig) -> dict[str, Any]:
    """What every checkpoint's config records of its env: the config and the observation layout it
    makes (``obs_shapes``, checked against the env a checkpoint is loaded for)."""
    return {"env": env_cfg.to_dict(), "obs_shapes": {k: list(v) for k, v in obs_shapes(env_cfg).items()}}


def write_checkpoint(
    run_dir: Path,
    step: int | str,
    config: dict[str, Any],
    tensor_files: dict[str, dict[str, torch.Tensor]],
    json_files: dict[str, Any] | None = None,
    superseded: Callable[[Path], bool] | None = None,
) -> Path:
    """The one checkpoint writer of every trainer: ``run_dir/checkpoints/<name>`` written atomically.

    ``step``: an env step count (the checkpoint ``step-N``) or a name (distill's ``round-NNNN``).
    ``config.json`` (``format`` added), one safetensors file per ``tensor_files`` entry (CPU
    tensors) and one JSON file per ``json_files`` entry go into a temporary directory, are fsynced,
    and the directory is renamed into place; only then is ``latest.json`` replaced. Pruning: the
    other checkpoint directories for which ``superseded`` is true are removed; by default the
    newest :data:`KEEP_CHECKPOINTS` ``step-*`` directories are kept.
    """
    ckpt_root = run_dir / "checkpoints"
    ckpt_root.mkdir(parents=True, exist_ok=True)
    name = f"step-{step:012d}" if isinstance(step, int) else step
    final = ckpt_root / name
    tmp = ckpt_root / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    (tmp / "config.json").write_text(json.dumps({"format": CHECKPOINT_FORMAT, **config}, indent=2))
    for fname, tensors in tensor_files.items():
        save_tensors(tmp / fname, tensors)
    for fname, data in (json_files or {}).items():
        (tmp / fname).write_text(json.dumps(data, indent=2))
    for f in tmp.iterdir():  # flush to disk before the directory becomes visible
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    atomic_write_text(run_dir / "latest.json", json.dumps({"checkpoint": f"checkpoints/{name}"}))
    if superseded is None:
        old = sorted(p for p in ckpt_root.iterdir() if p.name.startswith("step-") and p != final)
        gone = old[: max(0, len(old) - (KEEP_CHECKPOINTS - 1))]
    else:
        gone = [p for p in ckpt_root.iterdir() if p != final and not p.name.startswith(".") and superseded(p)]
    for p in gone:
        shutil.rmtree(p, ignore_errors=True)
    return final
