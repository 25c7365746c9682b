"""Independent tasks over worker processes (``--jobs N``) or a Ray cluster (``--ray [ADDRESS]``).

One interface, :func:`run_tasks`, for the commands that fan independent tasks out (``gafd compare``,
``gafd library build``, ``gafd batch``): it calls a module-level function on each argument tuple and
yields ``(position, result)`` as tasks finish. The results do not depend on the backend: each task
carries everything it needs (its seeds included), so ``--jobs 2`` and ``--ray`` give the same numbers.

Ray (the ``ray`` extra) is imported only when ``--ray`` is given. ADDRESS is resolved as
``ray.init`` does: none (``--ray`` alone) connects to ``RAY_ADDRESS`` or the cluster last started
on this machine, else starts a local one; ``auto`` connects to a running cluster only; ``local``
always starts a new local one; ``HOST:PORT`` (a head node's GCS port, 6379 by default) or
``ray://HOST:PORT`` (the Ray Client port, 10001 by default) a given cluster. Every node must have the
same GAFD installed (the function is sent by reference, not by value), and files the tasks read or
write (part meshes, ``gafd batch`` folders) must lie at the same path on every node.
"""

from __future__ import annotations

import argparse
import contextlib
import socket
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from gafd.errors import ConfigError, GafdError

__all__ = ["WorkerDied", "add_ray_option", "check_parallel_args", "check_ray_address", "ray_available", "ray_session", "run_tasks"]

#: the ADDRESS words ``ray.init`` resolves itself
RAY_WORDS = ("auto", "local")
#: seconds a HOST:PORT is given to accept a TCP connection before ``--ray`` gives up
PROBE_TIMEOUT_S = 5.0


class WorkerDied(GafdError):
    """A worker process (or a Ray worker or node) died; the tasks it left unfinished are named."""


def ray_available() -> bool:
    """Whether the ``ray`` extra is installed."""
    import importlib.util

    return importlib.util.find_spec("ray") is not None


def check_ray_address(address: str, flag: str = "--ray") -> tuple[str, int] | None:
    """Check the form of a ``--ray`` ADDRESS (see the module docstring).

    Returns:
        ``(host, port)`` for ``HOST:PORT`` / ``ray://HOST:PORT``; None for ``""``, ``auto``, ``local``.

    Raises:
        ConfigError: any other form, or a port that is not 1 to 65535.
    """
    a = address.strip()
    if a in ("",) + RAY_WORDS:
        return None
    rest = a[len("ray://"):] if a.startswith("ray://") else a
    host, sep, port = rest.rpartition(":")
    if not sep or not host or "/" in rest or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ConfigError(f"{flag} {address!r}: not a Ray address; give nothing (a local Ray), auto, local, "
                          f"HOST:PORT (a head node, e.g. 10.0.0.5:6379) or ray://HOST:PORT (Ray Client, e.g. ray://10.0.0.5:10001)")
    return host.strip("[]"), int(port)


def add_ray_option(p: argparse.ArgumentParser) -> None:
    """Add ``--ray [ADDRESS]`` to a command's parser (``args.ray``: None without it, ``""`` alone)."""
    p.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                   help="run the tasks on Ray (the ray extra) instead of --jobs: alone, a local Ray (or RAY_ADDRESS); "
                        "auto, HOST:PORT or ray://HOST:10001 for a cluster; same results as --jobs")


def check_parallel_args(jobs: int, ray: str | None) -> None:
    """``--jobs`` and ``--ray`` are checked before any work: one of them, a valid ADDRESS, ray installed.

    Raises:
        ConfigError: ``jobs`` < 1, both given, a malformed ADDRESS, or ``--ray`` without the ``ray`` extra.
    """
    if jobs < 1:
        raise ConfigError(f"--jobs must be >= 1, got {jobs}")
    if ray is None:
        return
    if jobs > 1:
        raise ConfigError(f"give --jobs {jobs} or --ray, not both (on Ray every CPU of the cluster runs a task)")
    check_ray_address(ray)
    if not ray_available():
        raise ConfigError('--ray needs the ray extra: pip install -c constraints.txt -e ".[ray]"')


@contextlib.contextmanager
def ray_session(address: str) -> Iterator[Any]:
    """Connected to Ray for the ``with`` block: the running session if this process has one (kept
    open afterwards), else ``ray.init(address)``, shut down at the end.

    Raises:
        ConfigError: a malformed ADDRESS, a HOST:PORT that accepts no connection within
            :data:`PROBE_TIMEOUT_S`, ``auto`` with no cluster running, or Ray refusing to connect.
    """
    hp = check_ray_address(address)
    if not ray_available():
        raise ConfigError('--ray needs the ray extra: pip install -c constraints.txt -e ".[ray]"')
    import ray

    if ray.is_initialized():
        yield ray
        return
    if hp is not None:  # a fast, clear failure instead of Ray's long connection retries
        try:
            socket.create_connection(hp, timeout=PROBE_TIMEOUT_S).close()
        except OSError as e:
            raise ConfigError(f"--ray {address}: no Ray cluster answers at {hp[0]}:{hp[1]} ({e.strerror or e}); "
                              f"start one with `ray start --head` or check the address") from None
    a = address.strip() or None
    try:
        ray.init(address=a, include_dashboard=False, log_to_driver=False, configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as e:
        raise ConfigError(f"--ray {address or '(local)'}: cannot connect to Ray: {' '.join(str(e).split())}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _pool_tasks(fn: Callable[..., Any], args: Sequence[tuple], jobs: int, initializer: Callable[..., Any] | None,
                initargs: tuple, mp_context: str) -> Iterator[tuple[int, Any]]:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    done: set[int] = set()
    with ProcessPoolExecutor(max_workers=min(jobs, len(args)), mp_context=mp.get_context(mp_context),
                             initializer=initializer, initargs=initargs) as ex:
        futs = {ex.submit(fn, *a): j for j, a in enumerate(args)}
        try:
            for f in as_completed(futs):
                j = futs[f]
                res = f.result()
                done.add(j)
                yield j, res
        except BrokenProcessPool as e:
            raise WorkerDied(f"a worker process died; tasks not finished: {[j for j in range(len(args)) if j not in done]}") from e


def _ray_tasks(fn: Callable[..., Any], args: Sequence[tuple], address: str) -> Iterator[tuple[int, Any]]:
    with ray_session(address) as ray:
        from ray.exceptions import NodeDiedError, RayTaskError, WorkerCrashedError

        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = {remote.remote(*a): j for j, a in enumerate(args)}
        pending = list(refs)
        done: set[int] = set()
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for r in ready:
                    try:
                        res = ray.get(r)
                    except RayTaskError as e:  # the task's own exception, as it was raised
                        cause = e.cause if isinstance(e.cause, BaseException) else None
                        if isinstance(cause, GafdError):
                            raise cause from None
                        raise
                    done.add(refs[r])
                    yield refs[r], res
        except (WorkerCrashedError, NodeDiedError) as e:
            raise WorkerDied(f"a Ray worker died; tasks not finished: {[j for j in range(len(args)) if j not in done]}") from e
        finally:
            for r in pending:
                ray.cancel(r, force=True)


def run_tasks(fn: Callable[..., Any], args: Sequence[tuple], *, jobs: int = 1, ray: str | None = None,
              initializer: Callable[..., Any] | None = None, initargs: tuple = (),
              mp_context: str = "forkserver") -> Iterator[tuple[int, Any]]:
    """``fn(*a)`` for every ``a`` in ``args``; yields ``(position in args, result)`` as tasks finish.

    Args:
        fn: a module-level function (sent by reference to the workers), its results picklable.
        args: one argument tuple per task.
        jobs: worker processes; 1 runs every task here, in order (``initializer`` is not called).
        ray: a Ray ADDRESS (``""`` for the default resolution, see the module docstring): the tasks
            run as Ray tasks, one CPU each (``jobs`` must then be 1; ``initializer`` is not called:
            a worker that needs set-up does it on its first task, e.g. behind ``functools.cache``).
        initializer, initargs: called once in each worker process of the ``jobs`` pool.
        mp_context: the multiprocessing start method of the pool.

    Raises:
        ConfigError: bad ``jobs`` / ``ray`` (see :func:`check_parallel_args`, :func:`ray_session`).
        WorkerDied: a worker process died. A task's own exception is re-raised as it is.
    """
    check_parallel_args(jobs, ray)
    if ray is not None:
        yield from _ray_tasks(fn, args, ray)
    elif jobs == 1 or len(args) <= 1:
        for j, a in enumerate(args):
            yield j, fn(*a)
    else:
        yield from _pool_tasks(fn, args, jobs, initializer, initargs, mp_context)
