"""What the ROS nodes share with the offline tools (bag evaluation, the demo, the episode scripts).

* :func:`make_node_policy`: what ``-p model:=…`` (and ``bag-eval --policy``) means: a checkpoint
  directory, a method name, or "" / "default" for the default policy;
* :func:`node_policy`: the policy ``policy_node`` acts with (that resolution, its precision, its
  traced forward, its shield), so that an offline check can act exactly as the node does;
* :func:`command_from_action`: the ``cmd`` encoding of an action, as the env computes it;
* :func:`with_shield`: a policy under a named shield (:data:`SHIELDS`), as eval and the node take it;
* :func:`mpc_params`: what ``-p mpc_params:=…`` (and ``--mpc-params``) means: ``MPCParams`` overrides
  for ``model:=mpc`` and ``shield:=mpc``, e.g. ``flow_model=map,static_model=map,forecast=learned``;
* :class:`MemoryPolicy`: a policy trained with the memory features (``sensors.memory``) acting on
  observations without them (the node's, a bag's): it keeps the maps itself, as the env does;
* :func:`display_path`: a path as reports print it (relative to the working directory below it).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from marineformer.config import EnvConfig
from marineformer.errors import CheckpointError, ConfigError
from marineformer.protocols import BatchPolicy

if TYPE_CHECKING:
    from marineformer.baselines.mpc import MPCParams

__all__ = [
    "SHIELDS",
    "MemoryPolicy",
    "NodePolicy",
    "command_from_action",
    "default_model_dir",
    "display_path",
    "make_node_policy",
    "mpc_params",
    "node_policy",
    "with_shield",
]


def default_model_dir() -> Path | None:
    """The default policy's directory, ``models/<DEFAULT_POLICY>`` (None if it is not there)."""
    from marineformer.policies.catalog import DEFAULT_POLICY, MODELS_DIR

    path = MODELS_DIR / DEFAULT_POLICY
    return path if (path / "config.json").is_file() else None


def mpc_params(spec: str | None) -> MPCParams | None:
    """``MPCParams`` from comma-separated ``key=value`` overrides of its defaults (values as Python
    literals, a bare word as a string: ``flow_model=map,static_model=map,forecast=learned``,
    ``noise=(0.02, 0.05)``); None for "" (the defaults). An unknown field or a bad value is a
    ConfigError that names it."""
    import ast
    from dataclasses import fields

    from marineformer.baselines.mpc import MPCParams

    text = (spec or "").strip()
    if not text:
        return None
    items, depth, cur = [], 0, ""
    for ch in text:  # split on the commas outside brackets (a tuple value keeps its own)
        depth += ch in "([{"
        depth -= ch in ")]}"
        if ch == "," and depth == 0:
            items.append(cur)
            cur = ""
        else:
            cur += ch
    items.append(cur)
    known = [f.name for f in fields(MPCParams)]
    kw: dict[str, Any] = {}
    for item in (i.strip() for i in items):
        key, eq, value = (part.strip() for part in item.partition("="))
        if not eq or not key:
            raise ConfigError(f"mpc_params item {item!r}: give key=value (e.g. flow_model=map)")
        if key not in known:
            raise ConfigError(f"mpc_params: {key!r} is no MPCParams field (fields: {', '.join(known)})")
        try:
            kw[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            kw[key] = value  # a bare word: a string such as map
    return MPCParams(**kw)


def make_node_policy(
    spec: str | None, cfg: EnvConfig, mpc: MPCParams | None = None
) -> tuple[Any, str, EnvConfig]:
    """The batch-of-one policy for ``spec``: a checkpoint directory, a method name (a learned one
    stands for its shipped policy, refused if it has none), or "" / "default" for the default policy
    (:data:`marineformer.policies.catalog.DEFAULT_POLICY` under ``models/``) when present, else APF. Returns (policy, label naming what it resolved to, env config).
    ``mpc``: the MPC's parameters when ``spec`` is ``mpc`` (None: its defaults).

    A path that does not exist is refused (CheckpointError), an unknown method too (ConfigError)."""
    from marineformer.policies.catalog import SHIPPED, shipped_checkpoint
    from marineformer.policies.registry import available_methods, make_policy

    spec = (spec or "").strip()
    if spec in ("", "default"):
        found = default_model_dir()
        spec = str(found) if found is not None else "apf"
    elif spec in SHIPPED:
        spec = str(shipped_checkpoint(spec))
    path = Path(spec).expanduser()
    if path.exists():
        from marineformer.policies.checkpoints import load_batch_policy, read_checkpoint

        ckpt_cfg = read_checkpoint(path).env_cfg
        # the checkpoint's sensors and limits, the requested test set's obstacles
        env_cfg = ckpt_cfg.replace(obstacles=cfg.obstacles).validate()
        policy: Any = load_batch_policy(path, 1, env_cfg)
        if env_cfg.sensors.memory:  # the node's observation has no maps: the policy keeps them
            policy = MemoryPolicy(policy, env_cfg, 1)
        return policy, f"checkpoint {display_path(path)}", env_cfg
    if "/" in spec or spec.startswith((".", "~")):
        raise CheckpointError(
            f"no policy directory at {spec!r}: give an existing checkpoint directory, 'default', or a method "
            f"({', '.join(available_methods())})"
        )
    if spec == "mpc" and mpc is not None:
        from marineformer.baselines.mpc import MPCPolicy

        return MPCPolicy(cfg, 1, mpc), spec, cfg
    return make_policy(spec, cfg, 1), spec, cfg


class MemoryPolicy:
    """``inner`` (trained on observations with the memory features, :data:`marineformer.spaces.MEMORY_KEYS`)
    acting on observations without them: a :class:`~marineformer.mapping.features.MemoryFeatures` of its
    own folds each observation ``act`` gets into the envs' maps and adds the features, as the env does
    with ``sensors.memory`` (so the node and a bag's replay act as ``marineformer eval``); ``reset``
    forgets the envs' maps with their history. An observation that already has the features is passed
    on as it is. Other attributes (``set_precision``, ...) are the inner policy's."""

    def __init__(self, inner: BatchPolicy, cfg: EnvConfig, num_envs: int) -> None:
        from marineformer.mapping.features import MemoryFeatures

        self.inner = inner
        self.memory = MemoryFeatures(cfg, num_envs)

    def reset(self, env_mask: np.ndarray) -> None:
        self.inner.reset(env_mask)
        self.memory.reset(env_mask)

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        from marineformer.spaces import MEMORY_KEYS

        if all(k in obs for k in MEMORY_KEYS):
            return self.inner.act(obs)
        full = {k: np.asarray(v, np.float32) for k, v in obs.items()}
        full.update(self.memory.observe(full))
        return self.inner.act(full)

    def trace(self) -> MemoryPolicy:
        """The inner policy acts with its traced forward; the features stay as they are."""
        self.inner.trace()  # type: ignore[attr-defined]  # a learned policy (MarineBatchPolicy)
        return self

    def __getattr__(self, name: str) -> Any:
        if name == "inner":  # not set yet (copy, unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.inner, name)


class NodePolicy(NamedTuple):
    policy: Any  # the batch-of-one policy (a shield around it when asked)
    name: str  # what it is, for logs: "checkpoint models/mf-dagger5 (traced) + shield mpc"
    resolved: str  # the checkpoint directory or method the model resolved to
    cfg: EnvConfig
    warnings: list[str]


def node_policy(
    spec: str | None,
    cfg: EnvConfig,
    traced: bool = True,
    precision: str = "float32",
    shield: str = "",
    mpc: str = "",
) -> NodePolicy:
    """What ``policy_node -p model:=SPEC -p traced:=… -p precision:=… -p shield:=… -p mpc_params:=…``
    acts with. A learned model in float32 acts with its traced forward when ``traced`` (one whose
    trace does not check out acts eagerly, with a warning); in float64 it acts eagerly. ``mpc``: the
    MPC's parameters for ``model:=mpc`` and ``shield:=mpc`` (:func:`mpc_params`; "" the defaults).
    Act with it on one torch thread, as the node does by default."""
    from marineformer.errors import ConfigError
    from marineformer.policies.checkpoints import PRECISIONS

    if precision not in PRECISIONS:
        raise ConfigError(f"precision={precision!r} is invalid: allowed {', '.join(PRECISIONS)}")
    params = mpc_params(mpc)
    policy, name, env_cfg = make_node_policy(spec, cfg, params)
    resolved = name.removeprefix("checkpoint ")
    warnings: list[str] = []
    if hasattr(policy, "set_precision"):
        policy.set_precision(precision)
        if precision != "float32":
            name += f" ({precision})"
        elif traced:
            from marineformer.nn.traced import TraceError

            try:
                policy.trace()
                name += " (traced)"
            except TraceError as exc:  # this network's trace did not check out: act eagerly, and say so
                warnings.append(f"{exc}; acting with the eager forward")
    shield = (shield or "").strip()
    policy = with_shield(policy, shield, env_cfg, 1, params)
    if shield:
        name += f" + shield {shield}"
    if params is not None and (resolved == "mpc" or shield):
        name += f" ({(mpc or '').strip()})"
    return NodePolicy(policy, name, resolved, env_cfg, warnings)


def command_from_action(water_speed: float, action: np.ndarray, cfg: EnvConfig) -> tuple[float, float]:
    """(commanded steering speed, Δθ) of an action: clip(v + Δv, 0, v_max) as the env computes it."""
    w = cfg.world
    dv = min(max(float(action[0]), -w.max_delta_v), w.max_delta_v)
    dth = min(max(float(action[1]), -w.max_delta_theta), w.max_delta_theta)
    return min(max(water_speed + dv, 0.0), w.max_steer_speed), dth


SHIELDS = (None, "mpc")  # what ``evaluate(shield=...)`` / ``marineformer eval --shield`` take


def with_shield(
    policy: BatchPolicy, shield: str | None, cfg: EnvConfig, num_envs: int, mpc: MPCParams | None = None
) -> BatchPolicy:
    """``policy`` under the named shield (None or "" for none; ``mpc``: the shield's MPCParams, None its
    defaults); ConfigError for an unknown one."""
    if not shield:
        return policy
    if shield not in SHIELDS:
        raise ConfigError(
            f"shield {shield!r} is invalid (--shield, or shield:= for the node): allowed "
            f"{', '.join(s for s in SHIELDS if s)}"
        )
    from marineformer.baselines.mpc import ShieldedPolicy

    return ShieldedPolicy(policy, cfg, num_envs, mpc)


def display_path(path: Path) -> Path:
    """``path`` relative to the working directory when it lies below it (reports name no machine paths)."""
    path = path.resolve()
    return path.relative_to(Path.cwd()) if path.is_relative_to(Path.cwd()) else path
