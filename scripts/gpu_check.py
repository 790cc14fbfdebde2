"""The project's checks on a CUDA machine, in one command and one JSON (run by scripts/gpu_check.sh).

    scripts/gpu_check.sh [--python PY] [--wheels DIR] [--out FILE] [--cpu] [--timeout S]

Three steps, each timed, under one deadline (``--timeout``, default 480 s = 8 minutes):

1. ``tests``: the CUDA-marked tests (``pytest -m cuda`` over the test files that hold them);
2. ``bench_distill``: ``bench/distill.py --device cuda --fit-only``: the default student's fit steps per
   second on the GPU, eager and through ``torch.compile``, against the same run's CPU figure;
3. ``dagger_fit``: a short ``marineformer distill --device cuda`` (labels made here by the planner on the
   CPU, the student fitted on the GPU), then its checkpoint evaluated on the CPU (it must load there).

It needs only a Python that has torch (a CUDA build; no virtual environment is built): this file uses
the standard library alone, and the project's other pinned needs (``requirements()``: the core's
dependencies of pyproject.toml, torch excepted, and pytest) are taken from that Python when it has
them at the pinned versions, else installed from a wheel directory (``--wheels DIR``) into
``.gpu_check/site``, which goes first on the steps' ``PYTHONPATH`` (that Python's own packages are left
as they are). On a machine with the internet and the same Python::

    python -m pip download -d wheels -c requirements.lock $(scripts/gpu_check.sh --requirements)

What is missing (torch, a CUDA device, a pinned package without --wheels) is one line on stderr and
exit status 2 (3: no CUDA device). ``--cpu`` runs the same steps on the CPU (a dry run of the
pipeline on a machine without a GPU: the CUDA tests then skip). The JSON (``--out``, default
``results/gpu-check.json``) holds each step's status, seconds and numbers, and ``ok``; the exit status
is 0 when every step passed, 1 otherwise.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import os
import platform
import re
import shlex
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
SITE = REPO / ".gpu_check" / "site"
EXTRA = ("pytest",)  # beyond the core's dependencies: what the CUDA tests run with (its pin: the test extra)
DEFAULT_TIMEOUT = 480.0


class Missing(Exception):
    """Something the check needs is not there: its one line says what and how to get it; ``code`` the
    exit status (2, or 3 for a machine without a CUDA device)."""

    def __init__(self, message: str, code: int = 2) -> None:
        super().__init__(message)
        self.code = code


def _pins(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        m = re.fullmatch(r"\s*([A-Za-z0-9_.\-]+)\s*==\s*([^\s;]+)\s*", item)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def requirements() -> list[str]:
    """``name==version`` of everything the steps import besides torch: the core's dependencies
    (pyproject.toml) and pytest, at their pins."""
    try:
        import tomllib
    except ImportError:  # Python 3.10: the project needs 3.11's tomllib (recipes, sweeps) anyway
        raise Missing(
            f"{sys.executable} is Python {platform.python_version()}: the project needs 3.11 or newer"
        ) from None
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    core = _pins(project["dependencies"])
    test = _pins(project["optional-dependencies"]["test"])
    core.pop("torch", None)
    return [f"{n}=={v}" for n, v in core.items()] + [f"{n}=={test[n]}" for n in EXTRA]


def _installed(name: str) -> str | None:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def missing(reqs: list[str], version_of: Callable[[str], str | None] = _installed) -> list[str]:
    """The requirements of ``reqs`` that are absent or at another version."""
    return [r for r in reqs if version_of(r.split("==")[0]) != r.split("==")[1]]


def torch_facts(cpu: bool) -> dict[str, Any]:
    """torch's version and CUDA device; Missing (one line) without torch or, unless ``cpu``, without CUDA."""
    import warnings

    try:
        with warnings.catch_warnings():  # torch without numpy warns: the check of the packages says it
            warnings.simplefilter("ignore")
            import torch
    except ImportError:
        raise Missing(
            f"{sys.executable} has no torch: install a CUDA build of the pinned torch first (pip install "
            "torch==2.13.0+cu128 --index-url https://download.pytorch.org/whl/cu128, or scripts/setup.sh --cuda) "
            "or pass --python PY"
        ) from None
    facts: dict[str, Any] = {"torch": torch.__version__, "torch_cuda": torch.version.cuda}
    if torch.cuda.is_available():
        facts["gpu"] = torch.cuda.get_device_name(0)
    elif not cpu:
        built = f"built for CUDA {torch.version.cuda}" if torch.version.cuda else "a CPU-only build"
        raise Missing(
            f"torch {torch.__version__} ({built}) sees no CUDA device: run this on a machine with an NVIDIA GPU "
            "and a CUDA build of torch (--cpu runs the same steps on the CPU)",
            code=3,
        )
    return facts


def ensure_packages(wheels: Path | None) -> list[str]:
    """Make the pinned requirements importable; returns those installed into SITE from ``wheels``."""
    reqs = requirements()
    need = missing(reqs, _site_or_installed)  # what an earlier run installed into SITE counts
    if not need:
        return []
    if wheels is None:
        raise Missing(
            f"{sys.executable} lacks {', '.join(need)}: pass --wheels DIR, a directory of their wheels "
            "(python -m pip download -d DIR -c requirements.lock $(scripts/gpu_check.sh --requirements))"
        )
    if not wheels.is_dir():
        raise Missing(f"--wheels {wheels} is not a directory of wheels")
    lock = [
        line for line in (REPO / "requirements.lock").read_text().splitlines() if not line.startswith("torch")
    ]
    SITE.parent.mkdir(parents=True, exist_ok=True)
    constraints = SITE.parent / "constraints.txt"
    constraints.write_text("\n".join(lock) + "\n")
    cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-index", "--find-links", str(wheels)]
    cmd += ["--target", str(SITE), "--upgrade", "-c", str(constraints), *need]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        last = [ln for ln in proc.stderr.splitlines() if ln.strip()][-1:] or ["(no output)"]
        raise Missing(f"installing {', '.join(need)} from {wheels} failed: {last[0].strip()}")
    importlib.invalidate_caches()
    still = missing(reqs, _site_or_installed)
    if still:
        raise Missing(f"{wheels} holds no wheel of {', '.join(still)} for this Python")
    return need


def _site_or_installed(name: str) -> str | None:
    for dist in importlib.metadata.distributions(path=[str(SITE)]):
        if _norm(dist.metadata["Name"]) == _norm(name):
            return dist.version
    return _installed(name)


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


class Steps:
    """Runs each step as a subprocess under the one deadline; records status, seconds, output tail."""

    def __init__(self, env: dict[str, str], deadline: float, logs: Path) -> None:
        self.env, self.deadline, self.logs = env, deadline, logs
        self.results: dict[str, dict[str, Any]] = {}

    def run(self, name: str, cmd: list[str]) -> dict[str, Any]:
        left = self.deadline - time.monotonic()
        log = self.logs / f"{name}.log"
        rec: dict[str, Any] = {"command": shlex.join(_shown(cmd)), "log": _shown_path(log)}
        if left < 5:
            rec |= {"status": "not run", "reason": "the deadline had passed"}
            self.results[name] = rec
            return rec
        t0 = time.monotonic()
        with open(log, "w") as out:
            try:
                rc = subprocess.run(
                    cmd, cwd=REPO, env=self.env, stdout=out, stderr=subprocess.STDOUT, timeout=left
                ).returncode
                rec["status"] = "passed" if rc == 0 else "failed"
                rec["exit"] = rc
            except subprocess.TimeoutExpired:
                rec["status"] = "timed out"
        rec["seconds"] = round(time.monotonic() - t0, 1)
        if rec["status"] != "passed":
            lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
            rec["tail"] = lines[-5:]
        self.results[name] = rec
        return rec


def _shown_path(p: Path) -> str:
    return str(p.relative_to(REPO)) if p.is_relative_to(REPO) else str(p)


def _shown(cmd: list[str]) -> list[str]:
    return [
        "python" if c == sys.executable else _shown_path(Path(c)) if c.startswith(str(REPO)) else c
        for c in cmd
    ]


def junit_counts(path: Path) -> dict[str, int]:
    """passed / failed / skipped of a pytest --junitxml report."""
    if not path.is_file():
        return {}
    suite = ET.parse(path).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")  # type: ignore[assignment]
    n = {k: int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped")}
    return {
        "passed": n["tests"] - n["failures"] - n["errors"] - n["skipped"],
        "failed": n["failures"] + n["errors"],
        "skipped": n["skipped"],
    }


def cuda_test_files() -> list[str]:
    return sorted(
        str(p.relative_to(REPO))
        for p in (REPO / "tests").glob("test_*.py")
        if "pytest.mark.cuda" in p.read_text()
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--wheels", type=Path, default=None, help="a directory of the pinned packages' wheels")
    ap.add_argument("--out", type=Path, default=REPO / "results" / "gpu-check.json", help="the JSON to write")
    ap.add_argument("--cpu", action="store_true", help="run the steps on the CPU (no GPU needed: a dry run)")
    ap.add_argument(
        "--timeout", type=float, default=DEFAULT_TIMEOUT, help="seconds for all steps (default 480)"
    )
    ap.add_argument(
        "--requirements", action="store_true", help="print the pinned packages it needs besides torch"
    )
    args = ap.parse_args(argv)
    try:
        if args.requirements:
            print(" ".join(requirements()))
            return 0
        if args.timeout < 60:
            raise Missing(f"--timeout {args.timeout:g}: give 60 seconds or more")
        facts = torch_facts(args.cpu)
        installed = ensure_packages(args.wheels)
    except Missing as exc:
        print(f"gpu_check: {exc}", file=sys.stderr)
        return exc.code
    t0 = time.monotonic()
    device = "cpu" if args.cpu else "cuda"
    work = REPO / ".gpu_check" / "run"
    if work.exists():
        import shutil

        shutil.rmtree(work)
    work.mkdir(parents=True)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SITE), str(REPO / "src"), env.get("PYTHONPATH", "")]).rstrip(
        os.pathsep
    )
    env["PYTHONUNBUFFERED"] = "1"
    steps = Steps(env, t0 + args.timeout, work)
    py = sys.executable

    files = cuda_test_files()
    junit = work / "cuda-tests.xml"
    cmd = [py, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "cuda", *files, "--junitxml", str(junit)]
    if files:
        rec = steps.run("tests", cmd)
    else:
        rec = steps.results["tests"] = {"status": "failed", "reason": "no test is marked cuda"}
    rec |= {"files": files, **junit_counts(junit)}
    if rec.get("exit") == 5 or (not args.cpu and rec.get("skipped")):  # none selected, or one skipped
        rec["status"] = "failed"

    bench = work / "bench-distill.json"
    bench_cmd = [
        py,
        str(REPO / "bench" / "distill.py"),
        "--device",
        device,
        "--fit-only",
        "--out",
        str(bench),
    ]
    # the CPU dry run: fewer steps on one thread (two threads crawl on a shared 2-core machine)
    bench_cmd += ["--fit-steps", "3", "--threads", "1"] if args.cpu else ["--fit-steps", "30"]
    rec = steps.run("bench_distill", bench_cmd)
    if bench.is_file():
        rec["fit"] = json.loads(bench.read_text())["fit"]

    run = work / "dagger"
    distill = [py, "-m", "marineformer", "distill", "--out", str(run), "--teacher", "sensor", "--rounds", "2"]
    distill += ["--first-labels", "1500", "--round-labels", "500", "--grad-steps", "100", "--batch", "16"]
    distill += ["--window", "16", "--threads", "1" if args.cpu else "2", "--device", device, "--no-progress"]
    rec = steps.run("dagger_fit", distill)
    latest = run / "latest.json"
    if rec["status"] == "passed" and latest.is_file():
        ckpt = run / json.loads(latest.read_text())["checkpoint"]
        cfg = json.loads((ckpt / "config.json").read_text())
        history = cfg.get("history", [])
        piece = (cfg.get("pieces") or [{}])[-1]
        rec["device"], rec["machine"] = piece.get("device"), piece.get("machine")
        rec["rounds"] = [
            {k: h.get(k) for k in ("round", "labels", "data", "loss", "grad_steps", "collect_s", "fit_s")}
            for h in history
        ]
        fit_s = sum(float(h.get("fit_s", 0.0)) for h in history)
        grad_steps = sum(float(h.get("grad_steps", 0.0)) for h in history)
        rec["fit_steps_per_s"] = round(grad_steps / fit_s, 2) if fit_s > 0 else None
        report = work / "dagger-eval-cpu.json"
        ev = steps.run(
            "dagger_eval_cpu",
            [py, "-m", "marineformer", "eval", "--method", "mf-dagger", "--checkpoint", str(ckpt),
             "--test-set", "val-1", "--episodes", "2", "--device", "cpu", "--out", str(report)],
        )  # fmt: skip
        if report.is_file():
            ev["summary"] = json.loads(report.read_text())["summary"]

    ok = all(r["status"] == "passed" for r in steps.results.values()) and len(steps.results) == 4
    out = {
        "format": 1,
        "ok": ok,
        "device": device,
        "python": platform.python_version(),
        "host": platform.node(),
        **facts,
        "installed_from_wheels": installed,
        "seconds": round(time.monotonic() - t0, 1),
        "timeout_s": args.timeout,
        "steps": steps.results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    for name, r in steps.results.items():
        extra = (
            f" ({r['passed']} passed, {r['failed']} failed, {r['skipped']} skipped)" if "passed" in r else ""
        )
        print(
            f"gpu_check: {name}: {r['status']}{extra}, {r.get('seconds', 0):.0f} s (log {r.get('log', '-')})"
        )
    print(
        f"gpu_check: {'ok' if ok else 'FAILED'} in {out['seconds']:.0f} s: wrote {_shown_path(args.out.resolve())}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
