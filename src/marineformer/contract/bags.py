"""Reading recorded bags of the contract's topics, ROS-free: ``rosbags`` only (``Stores.ROS2_JAZZY``).

A bag is a rosbag2 directory (``metadata.yaml`` + ``*.mcap``) or a bare ``.mcap`` file, as written by
``marine_nav recorder_node``. :func:`read_bag` reads one (a truncated file record by record up to the
damage, with a warning of what was recovered), :func:`bag_episodes` groups its messages into complete
episodes (a start and an end event), :func:`partial_episodes` names those cut short,
:func:`episode_sequences` rebuilds the (observation, action, reward, done) sequences the policy acted
on, and :func:`reindex_bag` rewrites a truncated bag as a readable one. Evaluating bags is
:mod:`marineformer.evaluation.bag_eval`'s.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from marineformer.config import EnvConfig, env_config_for
from marineformer.contract import codecs
from marineformer.contract import observation as obs_mod
from marineformer.errors import MarineFormerError

__all__ = [
    "BagError",
    "BagContents",
    "EpisodeRecord",
    "read_bag",
    "bag_namespace",
    "bag_episodes",
    "episode_events",
    "partial_episodes",
    "step_observations",
    "episode_env_config",
    "episode_sequences",
    "reindex_bag",
]


_MCAP_MAGIC = b"\x89MCAP0\r\n"


class BagError(MarineFormerError, RuntimeError):
    """A bag is missing, truncated or not a MarineFormer recording; the message says which."""


@dataclass
class BagContents:
    """Deserialised messages per topic, in log-time order, and what went wrong reading them."""

    path: Path
    messages: dict[str, list[tuple[int, Any]]] = field(default_factory=lambda: defaultdict(list))
    types: dict[str, str] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)  # what makes it no bag of ours (bad input)
    warnings: list[str] = field(default_factory=list)  # what was recovered: a cut file, no index
    truncated: bool = False
    # a truncated file's (first byte that could not be read, file size): its records end there
    cut_at: tuple[int, int] | None = None
    # (topic, msgtype, log time, CDR bytes) of every message, in file order (``keep_raw``: bag-reindex)
    raw: list[tuple[str, str, int, bytes]] | None = None


def _mcap_file(path: Path) -> Path:
    if path.is_file():
        return path
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if files:
            return files[0]
        raise BagError(f"{path} holds no .mcap file: record with marine_nav recorder_node (MCAP storage)")
    raise BagError(f"bag {path} does not exist")


def read_bag(path: Path | str, keep_raw: bool = False) -> BagContents:
    """All messages of a bag; indexed read with rosbags, record scan when the bag is damaged (what that
    recovered is in ``warnings``). ``keep_raw``: also each message's CDR bytes (``raw``)."""
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    out = BagContents(path, raw=[] if keep_raw else None)
    if path.is_dir() and (path / "metadata.yaml").is_file():
        from rosbags.rosbag2 import Reader

        try:
            with Reader(path) as reader:
                for conn, ts, raw in reader.messages():
                    _add(out, typestore, conn.topic, conn.msgtype, ts, raw)
            return out
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types for damaged files
            out.warnings.append(
                f"rosbags could not read {path} ({type(exc).__name__}: {exc}); scanned its records"
            )
            out.messages.clear()
            if out.raw is not None:
                out.raw.clear()
    elif path.is_dir():
        out.warnings.append(
            f"{path} has no metadata.yaml (the recorder did not close the bag); scanned its records "
            f"(marineformer bag-reindex {path} writes it)"
        )
    file = _mcap_file(path)
    _scan_mcap(file, out, typestore)
    if out.truncated and not out.types:  # cut before its first complete message (issue 55.4)
        n, m = out.cut_at or (0, 0)
        raise BagError(
            f"{file} is truncated at byte {n:,} of {m:,} and holds no complete message: nothing could be "
            "read (a recorder killed before its first chunk reached the disk, or a copy cut short); "
            "evaluate the bag it was copied from, or record again"
        )
    for msgs in out.messages.values():
        msgs.sort(key=lambda m: m[0])
    return out


def _add(
    out: BagContents, typestore: Any, topic: str, msgtype: str, ts: int, raw: bytes | memoryview
) -> None:
    out.types[topic] = msgtype
    if out.raw is not None:
        out.raw.append((topic, msgtype, int(ts), bytes(raw)))
    try:
        msg = typestore.deserialize_cdr(bytes(raw), msgtype)
    except Exception:  # noqa: BLE001 - a foreign type or a damaged message: skip it
        return
    out.messages[topic].append((int(ts), msg))


def _scan_mcap(file: Path, out: BagContents, typestore: Any) -> None:
    """Read MCAP records in order, tolerating a cut anywhere (complete records are kept)."""
    data = file.read_bytes()
    if _MCAP_MAGIC.startswith(data):  # cut inside the magic (an empty file too): nothing to read
        out.truncated, out.cut_at = True, (0, len(data))
        return
    if not data.startswith(_MCAP_MAGIC):
        raise BagError(f"{file} is not an MCAP file (bad magic): record with marine_nav recorder_node")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    footer = [False]

    def records(buf: bytes | memoryview, start: int, top: bool) -> None:
        pos, end = start, len(buf)
        while pos < end:
            if end - pos < 9:
                break
            op = buf[pos]
            (length,) = struct.unpack_from("<Q", buf, pos + 1)
            body_start = pos + 9
            if body_start + length > end:
                if top:
                    out.truncated = True
                    out.cut_at = (pos, len(data))
                    out.warnings.append(
                        f"{file} is truncated at byte {pos} of {len(data)} (an incomplete record): "
                        f"read the complete records before it, {len(data) - pos:,} bytes "
                        f"({100 * (len(data) - pos) / len(data):.1f} %) unreadable"
                    )
                return
            body = memoryview(buf)[body_start : body_start + length]
            if op == 0x03:
                (sid,) = struct.unpack_from("<H", body, 0)
                (n,) = struct.unpack_from("<I", body, 2)
                schemas[sid] = bytes(body[6 : 6 + n]).decode()
            elif op == 0x04:
                cid, sid = struct.unpack_from("<HH", body, 0)
                (n,) = struct.unpack_from("<I", body, 4)
                topic = bytes(body[8 : 8 + n]).decode()
                channels[cid] = (topic, schemas.get(sid, ""))
            elif op == 0x05:
                (cid,) = struct.unpack_from("<H", body, 0)
                (log_time,) = struct.unpack_from("<Q", body, 6)
                if cid in channels:
                    topic, msgtype = channels[cid]
                    _add(out, typestore, topic, msgtype, log_time, body[22:])
            elif op == 0x06 and top:
                (usize,) = struct.unpack_from("<Q", body, 16)
                (n,) = struct.unpack_from("<I", body, 28)
                comp = bytes(body[32 : 32 + n]).decode()
                (csize,) = struct.unpack_from("<Q", body, 32 + n)
                payload = bytes(body[40 + n : 40 + n + csize])
                if comp == "zstd":
                    import zstandard

                    payload = zstandard.ZstdDecompressor().decompress(payload, max_output_size=usize)
                elif comp:
                    out.warnings.append(f"{file}: chunk compression {comp!r} is not supported; chunk skipped")
                    payload = b""
                records(payload, 0, False)
            elif op == 0x02:
                footer[0] = True
                return
            pos = body_start + length

    records(data, len(_MCAP_MAGIC), True)
    if not footer[0] and not out.truncated:
        out.truncated = True
        out.cut_at = (len(data), len(data))
        out.warnings.append(f"{file} ends without an MCAP footer (the recorder did not close it)")


@dataclass
class EpisodeRecord:
    """One complete episode of a bag: its events and its steps' messages keyed by stamp."""

    start: dict[str, Any]
    end: dict[str, Any]
    steps: dict[int, dict[str, Any]]  # stamp -> relative topic -> message
    goal: Any | None
    cmds: dict[int, Any]


def bag_namespace(contents: BagContents) -> str:
    for topic, t in contents.types.items():
        if topic.endswith("/episode") and t == "std_msgs/msg/String":
            return topic[: -len("/episode")]
    found = ", ".join(f"{k} ({v})" for k, v in sorted(contents.types.items())[:8]) or "no topics"
    if contents.cut_at is not None:  # a recording cut before its first episode event, or a foreign one
        n, m = contents.cut_at
        raise BagError(
            f"{contents.path} is truncated at byte {n:,} of {m:,} and what could be read holds no MarineFormer "
            f"episode topic (<ns>/episode, std_msgs/msg/String; found {found}): the events may lie in the "
            "part cut off"
        )
    raise BagError(
        f"{contents.path} holds no MarineFormer episode topic (<ns>/episode, std_msgs/msg/String): "
        f"it is not a marine_nav recording (found {found})"
    )


def bag_episodes(contents: BagContents) -> tuple[list[EpisodeRecord], str]:
    """The complete episodes of a bag (start and end events), and the bag's namespace."""
    ns = bag_namespace(contents)
    events = episode_events(contents, ns)
    by_stamp: dict[int, dict[str, Any]] = defaultdict(dict)
    topics = obs_mod.topics_module()

    for name in topics.SENSOR_TOPICS:
        for _, msg in contents.messages.get(f"{ns}/{name}", []):
            by_stamp[codecs.stamp_to_ns(msg.header.stamp)][name] = msg
    goals = sorted(
        ((codecs.stamp_to_ns(m.header.stamp), m) for _, m in contents.messages.get(f"{ns}/goal", [])),
        key=lambda x: x[0],
    )
    cmds: dict[int, Any] = {}
    for _, msg in contents.messages.get(f"{ns}/cmd", []):
        cmds.setdefault(codecs.stamp_to_ns(msg.header.stamp), msg)
    episodes = []
    start: dict[str, Any] | None = None
    for ev in events:
        kind = ev.get("event")
        if kind == "start":
            start = ev
        elif kind == "end" and start is not None and ev.get("episode") == start.get("episode"):
            lo, hi = int(start["stamp_ns"]), int(ev["stamp_ns"])
            steps = {s: m for s, m in sorted(by_stamp.items()) if lo <= s <= hi}
            goal = next((m for s, m in reversed(goals) if s <= lo), goals[-1][1] if goals else None)
            episodes.append(
                EpisodeRecord(start, ev, steps, goal, {s: c for s, c in cmds.items() if lo <= s <= hi})
            )
            start = None
    return episodes, ns


def episode_events(contents: BagContents, ns: str) -> list[dict[str, Any]]:
    """The bag's episode events in order (a malformed one is skipped)."""
    events = []
    for _, msg in contents.messages.get(f"{ns}/episode", []):
        try:
            events.append(codecs.decode_episode(msg))
        except Exception:  # noqa: BLE001 - a malformed event is skipped
            continue
    return events


def partial_episodes(contents: BagContents, ns: str, complete: list[EpisodeRecord]) -> list[int]:
    """The episodes the bag saw start but not end (a stopped simulator, a killed recorder)."""
    done = {int(ep.end["episode"]) for ep in complete}
    started = {
        int(ev["episode"])
        for ev in episode_events(contents, ns)
        if ev.get("event") == "start" and "episode" in ev
    }
    return sorted(started - done)


def step_observations(ep: EpisodeRecord, layout: Any) -> list[tuple[int, dict[str, np.ndarray], Any]]:
    """(stamp, observation, StepData) of every complete step of an episode, in order."""
    out = []
    for stamp, msgs in sorted(ep.steps.items()):
        asm = obs_mod.StepAssembler(layout)
        try:
            if ep.goal is not None:
                asm.add("goal", ep.goal)
            for name, msg in msgs.items():
                asm.add(name, msg)
            step = asm.pop_complete()
        except obs_mod.CodecError:
            continue
        if step is not None:
            out.append((stamp, obs_mod.build_observation(step, layout), step))
    return out


def episode_env_config(ep: EpisodeRecord) -> EnvConfig:
    return env_config_for(str(ep.start.get("test_set", "test-2")))


def episode_sequences(path: Path | str) -> list[dict[str, Any]]:
    """(observation, action, reward, done) sequences of a bag's complete episodes.

    Per episode: ``obs`` dict of (T, …) float32 arrays (the observations the
    policy acted on), ``actions`` (T, 2) float32 recovered from the recorded
    commands (Δv = speed − v, clipped to the limits; Δθ = rate·dt), ``rewards``
    (T,) and ``dones`` (T,) (True at the last step). The reward is the part of
    paper eq. 8–11 that the recorded topics determine: r_pot + r_cf on every
    step, r_g / r_c on the last when the episode ended in success / collision; the
    predicted-collision terms need the simulator's full state and are not rebuilt.
    """
    contents = read_bag(path)
    episodes, _ = bag_episodes(contents)
    out = []
    for ep in episodes:
        cfg = episode_env_config(ep)
        w, r = cfg.world, cfg.reward
        layout = obs_mod.SensorLayout.from_config(cfg)
        seq = step_observations(ep, layout)
        obs_list, actions, dists = [], [], []
        for stamp, obs, step in seq:
            dists.append(float(np.hypot(*(step.odom.position - step.goal))))
            rec = ep.cmds.get(stamp)
            if stamp >= int(ep.end["stamp_ns"]) or rec is None:
                continue
            _, speed, dth = codecs.decode_cmd(rec, w.dt)
            dv = min(max(speed - step.water_speed, -w.max_delta_v), w.max_delta_v)
            dth = min(max(dth, -w.max_delta_theta), w.max_delta_theta)
            obs_list.append(obs)
            actions.append((dv, dth))
        t = len(actions)
        if t == 0 or len(dists) < t + 1:
            continue
        d = np.asarray(dists[: t + 1])
        progress = d[:-1] - d[1:]
        rewards = (r.alpha * progress if r.use_pot else np.zeros(t)) + (
            np.where(progress < r.d_cf, r.stagnation, 0.0) if r.use_cf else 0.0
        )
        outcome = ep.end.get("outcome")
        if outcome == "success":
            rewards[-1] = r.goal
        elif outcome == "collision":
            rewards[-1] = r.collision
        dones = np.zeros(t, bool)
        dones[-1] = True
        out.append(
            {
                "episode": int(ep.end["episode"]),
                "test_set": ep.start.get("test_set"),
                "outcome": outcome,
                "obs": {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]},
                "actions": np.asarray(actions, np.float32),
                "rewards": rewards.astype(np.float32),
                "dones": dones,
            }
        )
    return out


def reindex_bag(path: Path | str) -> dict[str, Any]:
    """Rewrite a bag the recorder did not close (killed: no MCAP footer, no ``metadata.yaml``) as a
    readable one, as ``ros2 bag reindex`` does: every complete message of its ``.mcap`` into a new MCAP
    file with its summary and footer, and the bag's ``metadata.yaml``, so rosbags, the mcap tools and
    Foxglove read it. The original file is kept beside it as ``<file>.truncated``; nothing is lost.
    The new file has the rosbags writer's chunks (1 MiB, ros2 bag's MCAP storage writes 768 KiB ones),
    not the recorder's: it is written once, in a staging directory renamed into place, so no
    process is killed while it is open (issue 55.4); the recorder flushes its own every 0.5 s.
    Returns what was done (file, messages, topics, what the original lacked)."""
    import os
    import shutil

    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.is_dir():
        raise BagError(
            f"{path} is not a bag directory: give the recorder's output directory (it holds the .mcap)"
        )
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"{path} holds {len(files)} .mcap files: bag-reindex takes a directory with one")
    if (path / "metadata.yaml").is_file():
        try:
            with Reader(path) as reader:
                n = reader.message_count
            return {"bag": str(path), "reindexed": False, "messages": int(n), "reason": "already readable"}
        except Exception:  # noqa: BLE001 - an index rosbags cannot read: write it anew
            pass
    contents = read_bag(files[0], keep_raw=True)  # the record scan of the file itself
    if contents.errors:
        raise BagError("; ".join(contents.errors))
    raw = sorted(contents.raw or [], key=lambda m: m[2])
    if not raw:  # read_bag raised already when the file is cut before its first message
        raise BagError(f"{files[0]} holds no complete message: nothing to reindex")
    typestore = get_typestore(Stores.ROS2_JAZZY)
    staging = path.parent / f".{path.name}.reindex-{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    new = staging / path.name  # rosbags names the file after the bag directory
    try:
        with Writer(new, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conns: dict[tuple[str, str], Any] = {}
            for topic, msgtype, ts, data in raw:
                key = (topic, msgtype)
                if key not in conns:
                    conns[key] = writer.add_connection(topic, msgtype, typestore=typestore)
                writer.write(conns[key], ts, data)
        kept = files[0].with_name(files[0].name + ".truncated")
        os.replace(files[0], kept)
        for f in new.iterdir():
            os.replace(f, path / f.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return {
        "bag": str(path),
        "reindexed": True,
        "messages": len(raw),
        "topics": len({t for t, *_ in raw}),
        "recovered_from": contents.warnings,
        "original": str(kept),
    }
