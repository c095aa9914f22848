"""Run every (task, method, seed) of a study as its own ``examples.train`` process: locally or on Ray.

Usage::

    python -m benchmarks.sweep --tasks door-unlock-v3 lever-pull-v3 --methods ot ot-ads --seeds 1 2 3 4 5 \\
        --frames 150000 --obs state --jobs 2 --logdir benchmarks/results/study [-- EXTRA TRAIN FLAGS]
    python -m benchmarks.sweep ... --ray-address auto      # submit to a running Ray cluster
    python -m benchmarks.sweep ... --backend ray           # start a local Ray instance

Each run is ``python -m examples.train --task T --method M --seed S --frames N --obs O --logdir DIR
--torch-threads 1 --no-progress [EXTRA]`` with its output in ``DIR/T/M/seedS/`` (``eval.csv``,
``config.json``, ``checkpoint/``, ``progress.csv``; the run's own stdout/stderr in ``sweep.log``). The
sweep is resumable: a run whose checkpoint already reached ``--frames`` is skipped, a run with a
checkpoint goes on from it (``--resume``), a run that stopped before its first checkpoint starts again
(``--overwrite``). One line is printed when a run starts and one when it ends (with its last success
rate, gamma and k).

Backends: ``local`` (a pool of ``--jobs`` worker threads, each waiting on one training process),
``ray`` (one Ray task per run, ``num_cpus=1``; with ``--ray-address`` it joins that cluster, whose nodes
must see the same checkout and log directory, e.g. a shared file system; without it, a local Ray
instance with ``--jobs`` CPUs is started), ``auto`` (Ray when ``--ray-address`` is given, else local).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from examples.common import (
    DIE_WITH_PARENT_ENV,
    FAILED_FILE,
    STOPPED_AT_SUCCESS_KEY,
    CliParser,
    EvalCsvError,
    frames_arg,
    int_arg,
    read_eval_csv,
    run_path,
    seed_arg,
)

__all__ = ["SweepRun", "build_parser", "check_study", "main", "plan", "run_one"]

_ROOT = Path(__file__).resolve().parent.parent  # the checkout: runs start here so `examples` imports


@dataclass(frozen=True)
class SweepRun:
    """One training run of a sweep."""

    task: str
    method: str
    seed: int
    frames: int
    obs: str
    logdir: str
    extra: tuple[str, ...] = ()
    gym_env: bool = False  # ``task`` is a Gymnasium env id (``examples.train --env``), not a Meta-World task

    @property
    def directory(self) -> Path:
        return run_path(self.logdir, self.task, self.method, self.seed)

    @property
    def name(self) -> str:
        return f"{self.task} {self.method} seed{self.seed}"


def run_state(spec: SweepRun) -> tuple[str, int]:
    """``("done" | "failed" | "resume" | "new" | "restart", frames reached)`` of a run directory (``done``: it
    reached ``--frames``, or stopped at ``--stop-at-success``)."""
    state_file = spec.directory / "checkpoint" / "train_state.json"
    if (spec.directory / FAILED_FILE).is_file():  # diverged: reported as failed, never resumed or rerun
        return "failed", int(json.loads((spec.directory / FAILED_FILE).read_text()).get("frames", 0))
    if state_file.is_file():
        state = json.loads(state_file.read_text())
        frames = int(state.get("frames", 0))
        stopped = state.get(STOPPED_AT_SUCCESS_KEY) is not None  # --stop-at-success reached: done before --frames
        return ("done" if frames >= spec.frames or stopped else "resume"), frames
    if (spec.directory / "config.json").exists() or (spec.directory / "eval.csv").exists():
        return "restart", 0
    return "new", 0


def command(spec: SweepRun, state: str) -> list[str]:
    """The ``examples.train`` command line of a run in the given state."""
    cmd = [
        sys.executable,
        "-m",
        "examples.train",
        "--env" if spec.gym_env else "--task",
        spec.task,
        "--method",
        spec.method,
        "--seed",
        str(spec.seed),
        "--frames",
        str(spec.frames),
        "--obs",
        spec.obs,
        "--logdir",
        str(spec.logdir),
        "--torch-threads",
        "1",
        "--no-progress",
        *spec.extra,
    ]
    if state == "resume":
        cmd.append("--resume")
    elif state == "restart":
        cmd.append("--overwrite")
    return cmd


def _summary(spec: SweepRun) -> str:
    path = spec.directory / "eval.csv"
    if not path.is_file():
        return "no evaluation"
    try:
        rows = read_eval_csv(path)
    except (OSError, EvalCsvError) as err:
        return f"eval.csv unreadable: {err}"
    if not rows:
        return "no evaluation"
    last = rows[-1]
    gamma = last.get("gamma")
    return (
        f"{last['frames']} frames, success {last.get('success_rate')}, "
        f"gamma {gamma if gamma is None else round(gamma, 4)}, k {last.get('k')}"
    )


#: seconds between a running run's live lines (its last evaluation), printed when it has a new one
PROGRESS_EVERY_S = 120.0


def _wait(process: subprocess.Popen, spec: SweepRun, every: float) -> int:
    """Wait for a run's process; every ``every`` seconds print its newest evaluation, when there is a new one."""
    shown = None
    while True:
        try:
            return process.wait(timeout=every)
        except subprocess.TimeoutExpired:
            line = _summary(spec)
            if line != shown and line != "no evaluation":
                print(f"  {spec.name}: {line} (running)", flush=True)
                shown = line


def run_one(spec: SweepRun, progress_every: float = PROGRESS_EVERY_S) -> dict:
    """Run (or resume) one run to its end in a subprocess, printing a live line at each new evaluation (checked
    every ``progress_every`` seconds); return its outcome. Safe to call on a Ray worker."""
    state, frames = run_state(spec)
    if state == "done":
        return {"run": spec.name, "status": "skipped", "frames": frames, "summary": _summary(spec), "seconds": 0.0}
    if state == "failed":
        reason = json.loads((spec.directory / FAILED_FILE).read_text()).get("reason", "")
        return {
            "run": spec.name,
            "status": f"failed earlier at {frames} frames ({FAILED_FILE}: {reason})",
            "summary": _summary(spec),
            "seconds": 0.0,
        }
    spec.directory.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONUNBUFFERED="1")
    env[DIE_WITH_PARENT_ENV] = str(os.getpid())  # the run ends when the sweep dies, however it dies
    started = time.time()
    with open(spec.directory / "sweep.log", "a") as log:
        log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} {state}: {' '.join(command(spec, state))}\n")
        log.flush()
        process = subprocess.Popen(command(spec, state), cwd=_ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        try:
            code = _wait(process, spec, progress_every)
        except BaseException:  # Ctrl-C or an error here: never leave the run behind (as subprocess.call)
            process.kill()
            process.wait()
            raise
    status = "finished" if code == 0 else f"failed (exit {code}, see {spec.directory / 'sweep.log'})"
    return {
        "run": spec.name,
        "status": status,
        "state": state,
        "summary": _summary(spec),
        "seconds": round(time.time() - started, 1),
        "frames_trained": spec.frames - frames,
    }


class Progress:
    """The sweep's count of finished runs and its estimate of the time left.

    The estimate is the frames still to train times the wall seconds per frame of the runs this sweep
    finished (unknown before the first), shared among ``jobs`` parallel runs.
    """

    def __init__(self, specs: Sequence[SweepRun], jobs: int) -> None:
        self.total, self.done, self.jobs = len(specs), 0, max(1, int(jobs))
        self.states = {spec.name: run_state(spec) for spec in specs}  # at the sweep's start
        self.left = {  # frames still to train, per run not finished
            spec.name: spec.frames - self.states[spec.name][1]
            for spec in specs
            if self.states[spec.name][0] not in ("done", "failed")
        }
        self.seconds = self.frames = 0.0

    def record(self, result: dict) -> None:
        self.done += 1
        self.left.pop(result["run"], None)
        if result["status"] == "finished" and result.get("frames_trained", 0) > 0:
            self.seconds += result["seconds"]
            self.frames += result["frames_trained"]

    def eta(self) -> str:
        """E.g. ``"; 10 runs left (1.50M frames), about 6.2 h at this sweep's pace"`` (empty when unknown)."""
        if not self.left or not self.frames:
            return ""
        frames, runs = sum(self.left.values()), len(self.left)
        hours = frames * self.seconds / self.frames / min(self.jobs, runs) / 3600
        amount = f"{frames / 1e6:.2f}M" if frames >= 1e6 else f"{frames / 1e3:.0f}k"
        return f"; {runs} run{'s' * (runs > 1)} left ({amount} frames), about {hours:.1f} h at this sweep's pace"


def _targets(args: argparse.Namespace) -> list[tuple[str, bool]]:
    """``(name, is a Gymnasium env id)`` of every ``--tasks`` and ``--envs`` entry."""
    return [(t, False) for t in args.tasks or ()] + [(e, True) for e in getattr(args, "envs", None) or ()]


def plan(args: argparse.Namespace) -> list[SweepRun]:
    """Every (task, method, seed) of the sweep, seed by seed (all methods of a seed before the next seed,
    so that a sweep cut short leaves complete comparisons)."""
    extra = tuple(args.extra)
    return [
        SweepRun(task, method, int(seed), int(args.frames), args.obs, str(args.logdir), extra, gym)
        for (task, gym), seed, method in itertools.product(_targets(args), args.seeds, args.methods)
    ]


def _run_local(specs: list[SweepRun], jobs: int, report) -> list[dict]:
    results = []
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        futures = {}
        for spec in specs:
            futures[pool.submit(run_one, spec)] = spec
        for future in as_completed(futures):
            results.append(report(future.result()))
    return results


def _run_ray(specs: list[SweepRun], jobs: int, address: str | None, report) -> list[dict]:
    try:
        import ray
    except ImportError as err:
        raise SystemExit("--backend ray needs Ray: pip install -e '.[ray]' (or drop --backend ray)") from err
    started_here = not ray.is_initialized()
    if started_here:
        # Ray starts its workers at niceness 15, behind every ordinary process: a sweep's runs are the work
        # itself, so a local instance runs them at the niceness of the sweep (a cluster keeps its own setting)
        os.environ.setdefault("RAY_worker_niceness", "0")
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=jobs, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1)(run_one)
        pending = [remote.remote(spec) for spec in specs]
        results = []
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            results.append(report(ray.get(done[0])))
        return results
    finally:
        if started_here:
            ray.shutdown()


def build_parser() -> CliParser:
    """Command-line parser of ``python -m benchmarks.sweep``; its errors are one line, exit status 2."""
    parser = CliParser(
        prog="python -m benchmarks.sweep",
        description="Run every (task, method, seed) as its own examples.train process, resumably; "
        "flags after -- go to every examples.train call.",
    )
    parser.add_argument("--tasks", nargs="+", default=[], help="Meta-World tasks")
    parser.add_argument("--envs", nargs="+", default=[], help="Gymnasium env ids (examples.train --env)")
    parser.add_argument("--methods", nargs="+", required=True)
    parser.add_argument("--seeds", nargs="+", type=seed_arg, required=True)
    parser.add_argument(
        "--frames", type=frames_arg(1), required=True, help="environment frames per run (150000, 150k, 1.5m)"
    )
    parser.add_argument("--obs", choices=("state", "pixels"), default="state")
    parser.add_argument("--logdir", type=Path, default=Path("runs/sweep"))
    parser.add_argument(
        "--jobs", type=int_arg(1), default=max(1, (os.cpu_count() or 2)), help="runs at a time (local/Ray)"
    )
    parser.add_argument("--backend", choices=("auto", "local", "ray"), default="auto")
    parser.add_argument("--ray-address", default=None, help="Ray cluster address (e.g. auto or ray://host:10001)")
    parser.add_argument("extra", nargs=argparse.REMAINDER, help="-- then flags passed to examples.train")
    return parser


def check_study(args: argparse.Namespace) -> None:
    """Refuse, before any run starts or any folder is made, tasks and methods ``examples.train`` would
    refuse, and flags after ``--`` its parser would refuse.

    :raises ValueError: naming every unknown task and method, or the bad flag
    """
    import gymnasium as gym

    from ads_wrappers.envs.metaworld_tasks import task_spec
    from sb3_integration.methods import UnknownMethodError, parse_method

    problems = [] if args.tasks or args.envs else ["give --tasks (Meta-World) and/or --envs (Gymnasium env ids)"]
    for env_id in dict.fromkeys(args.envs):
        try:
            gym.spec(env_id)
        except gym.error.Error as err:
            problems.append(f"--envs: {err}")
    for task in dict.fromkeys(args.tasks):
        try:
            task_spec(task)
        except ValueError as err:
            problems.append(f"--tasks: {err}")
    for method in dict.fromkeys(args.methods):
        try:
            parse_method(method)
        except UnknownMethodError as err:
            problems.append(f"--methods: {err}")
    if problems:
        raise ValueError(" ".join(problems))
    _check_train_flags(plan(args)[0])


def _check_train_flags(spec: SweepRun) -> None:
    """Parse one run's ``examples.train`` command line with its own parser (nothing runs)."""
    from examples.train import build_parser as train_parser

    def refuse(message: str) -> None:
        raise ValueError(f"flags after -- ({' '.join(spec.extra)}): examples.train refuses them: {message}")

    parser = train_parser()
    parser.error = refuse  # type: ignore[method-assign]  # raise instead of exiting with train's name
    parser.parse_args(command(spec, "new")[3:])


def _check_backend(backend: str) -> None:
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError("--backend ray needs Ray: pip install -e '.[ray]' (or drop --backend ray)") from None


def main(argv: Sequence[str] | None = None) -> list[dict]:
    """Run the sweep; return one outcome per run. Bad input exits with status 2 and a one-line message, before
    any run starts or any folder is made; a failed run exits with status 1."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.extra and args.extra[0] == "--":
        args.extra = args.extra[1:]
    backend = args.backend
    if backend == "auto":
        backend = "ray" if args.ray_address else "local"
    try:
        check_study(args)
        _check_backend(backend)
    except ValueError as err:
        parser.fail(err)
    specs = plan(args)
    progress = Progress(specs, args.jobs)
    total = progress.total
    print(f"sweep: {total} runs ({backend}, {args.jobs} at a time) -> {args.logdir}", flush=True)
    for name, (state, frames) in progress.states.items():
        print(f"  {name}: {state}" + (f" from {frames} frames" if state == "resume" else ""), flush=True)

    def report(result: dict) -> dict:
        progress.record(result)
        print(
            f"[{progress.done}/{total}] {result['run']}: {result['status']} in {result['seconds']} s "
            f"({result['summary']}){progress.eta()}",
            flush=True,
        )
        return result

    if backend == "ray":
        results = _run_ray(specs, args.jobs, args.ray_address, report)
    else:
        results = _run_local(specs, args.jobs, report)
    failed = [r for r in results if r["status"].startswith("failed")]
    if failed:
        raise SystemExit(f"{len(failed)} of {total} runs failed: " + "; ".join(r["run"] for r in failed))
    return results


if __name__ == "__main__":
    main()
