"""Where ``sb3-iobc compare`` runs its runs: processes on this machine (the default) or Ray tasks on a cluster.

Both backends call the same function (:func:`sb3_iobc.app.compare.runner.run_one`) on the same :class:`RunSpec`; a
backend only decides where a run executes and collects its one-line report. Checkpoints, resuming and the result
files are therefore the same whichever backend ran them (a run started by one backend can be finished by the other).

**Ray** is an optional extra (``pip install 'sb3-iobc[ray]'``), imported here only, only for ``--backend ray``. Each
run is one Ray task asking for ``cpus_per_run`` CPUs and ``gpus_per_run`` GPUs; Ray retries a task whose worker died
(a killed process, a lost node), and the retry resumes from the run's last checkpoint as a rerun of the command would.

**Files on a cluster.** A task writes to ``spec.out`` on the node it runs on, and the driver summarizes its own
``--out``, so on several machines ``--out`` must be one shared folder (NFS, a mounted bucket) at the same absolute
path on every node. The driver checks it before any run: it writes a token file into ``--out`` and every task first
reads it back; a task that does not find it fails at once, naming its node, rather than train into a folder that
nobody summarizes. The workers must also be able to import this package (installed on every node, or shipped with a
``runtime_env``): see ``docs/ray.md``.
"""

from __future__ import annotations

import secrets
import socket
import sys
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

from sb3_iobc.app.compare.runner import RunSpec

Runner = Callable[[RunSpec], str]
"""Trains one run and returns its one-line report: :func:`sb3_iobc.app.compare.runner.run_one`."""
RAY_EXTRA = "pip install 'sb3-iobc[ray]'"
CHECK_PREFIX = ".ray-check-"
"""The driver's token file in ``--out`` (hidden, and never a ``*_s*.json`` run): removed when the driver ends."""


class BackendError(Exception):
    """The backend cannot start (Ray missing, no cluster at the address): one line for the user, before any run."""


class OutNotShared(RuntimeError):
    """A Ray task does not see the driver's ``--out``: the folder is not shared between the driver and that node."""


def _report(failed: list[str], spec: RunSpec, exc: BaseException) -> None:
    traceback.print_exception(exc)
    cause = getattr(exc, "cause", None)  # a RayTaskError carries the run's own exception: the line names that one
    shown = cause if isinstance(cause, BaseException) else exc
    print(f"{spec.stem}: failed: {type(shown).__name__}: {shown}", file=sys.stderr, flush=True)
    failed.append(spec.stem)


def run_local(specs: Sequence[RunSpec], run: Runner, workers: int) -> list[str]:
    """Run every spec in this process (``workers == 1``) or a pool of processes; a failing run does not stop the others.

    :param specs: the runs (finished ones return at once)
    :param run: the runner, :func:`~sb3_iobc.app.compare.runner.run_one`
    :param workers: parallel processes
    :return: the stems of the runs that failed
    """
    failed: list[str] = []
    if workers == 1:
        for spec in specs:
            try:
                print(run(spec), flush=True)
            except Exception as exc:
                _report(failed, spec, exc)
        return failed
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(run, spec): spec for spec in specs}
        for future in as_completed(futures):
            try:
                print(future.result(), flush=True)
            except Exception as exc:
                _report(failed, futures[future], exc)
    return failed


@dataclass
class RayOptions:
    """How ``--backend ray`` reaches its cluster and what each run asks of it.

    :param address: an existing cluster (``auto``, ``HOST:PORT``, ``ray://HOST:PORT``); None: start a local instance
    :param num_cpus: CPUs of the local instance (``--workers``); unused with ``address``, where the cluster's own
        resources decide how many runs go at once
    :param cpus_per_run: CPUs each run's task asks for
    :param gpus_per_run: GPUs each run's task asks for (a fraction shares one GPU between runs)
    :param runtime_env: Ray's runtime environment for the workers (e.g. ``{"pip": [...]}``); None: the job's own
    """

    address: str | None = None
    num_cpus: int = 1
    cpus_per_run: float = 1.0
    gpus_per_run: float = 0.0
    runtime_env: dict[str, Any] | None = field(default=None)


def import_ray() -> ModuleType:
    """Ray, imported on demand, so that the package and the local backend work without it.

    :raise BackendError: if Ray is not installed, with the extra that installs it
    """
    try:
        import ray
    except ImportError:
        raise BackendError(f"--backend ray needs Ray, which is not installed: {RAY_EXTRA}") from None
    return ray


def _check_reachable(address: str, timeout: float = 10.0) -> None:
    """Fail at once if nothing listens at a ``HOST:PORT`` address (``auto`` and the like are left to Ray).

    Ray itself retries an unreachable head for many minutes without a word; a user who mistyped the port should not
    wait for that.

    :raise BackendError: if a TCP connection to the address cannot be opened within ``timeout`` seconds
    """
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not host or not port.isdigit():
        return
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        raise BackendError(f"no Ray cluster at {address}: {exc} (is `ray start --head` running there?)") from exc


def check_shared(check: str, token: str) -> None:
    """Raise :class:`OutNotShared` unless the driver's token file ``check`` is readable here and holds ``token``."""
    try:
        found = Path(check).read_text()
    except OSError:
        found = None
    if found != token:
        folder = Path(check).parent
        raise OutNotShared(
            f"{folder} on node {socket.gethostname()} is not the driver's --out (its check file is missing): "
            "on a cluster --out must be a shared folder with the same absolute path on every node"
        )


def _task(run: Runner, spec: RunSpec, check: str, token: str) -> str:
    """What one Ray task does: check that the output folder is the driver's, then run (the same runner as locally)."""
    check_shared(check, token)
    return run(spec)


def run_ray(specs: Sequence[RunSpec], run: Runner, options: RayOptions) -> list[str]:
    """Run every spec as a Ray task; a failing run does not stop the others.

    Connects to ``options.address`` or starts a local instance with ``options.num_cpus`` CPUs (and shuts down what it
    started; an already initialised Ray, e.g. a notebook's or a test's, is used as it is and left running).

    :param specs: the runs; their ``out`` must be an absolute path, the same on every node
    :param run: the runner, :func:`~sb3_iobc.app.compare.runner.run_one` (shipped to the workers by reference)
    :param options: the cluster and the resources of each run
    :return: the stems of the runs that failed
    :raise BackendError: Ray is missing or the cluster cannot be reached
    """
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        # address="local" always starts a new instance: without it ray.init would join whatever RAY_ADDRESS names.
        kwargs: dict[str, Any] = {"address": "local", "num_cpus": options.num_cpus}
        if options.address:
            _check_reachable(options.address)
            kwargs = {"address": options.address}
        try:
            ray.init(**kwargs, runtime_env=options.runtime_env)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            where = f"the Ray cluster at {options.address}" if options.address else "a local Ray instance"
            raise BackendError(f"cannot start or reach {where}: {exc}") from exc
    token = secrets.token_hex(8)
    checks = {Path(spec.out) for spec in specs}
    try:
        for folder in checks:
            folder.mkdir(parents=True, exist_ok=True)
            (folder / f"{CHECK_PREFIX}{token}").write_text(token)
        task = ray.remote(_task).options(num_cpus=options.cpus_per_run, num_gpus=options.gpus_per_run)
        refs = {task.remote(run, spec, str(Path(spec.out) / f"{CHECK_PREFIX}{token}"), token): spec for spec in specs}
        failed: list[str] = []
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    print(ray.get(ref), flush=True)
                except Exception as exc:
                    _report(failed, refs[ref], exc)
        return failed
    finally:
        for folder in checks:
            (folder / f"{CHECK_PREFIX}{token}").unlink(missing_ok=True)
        if started:
            ray.shutdown()
