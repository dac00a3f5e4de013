"""Independent tasks on Ray (``--ray [ADDRESS]``): scenes of a dataset, rollouts of an evaluation.

Ray is an optional extra (``pip install 'infravla[ray]'``); nothing else in the package imports it.

- ``--ray`` (or ``--ray local``) starts a private Ray on this machine for the command's duration. Its
  processes listen and connect on 127.0.0.1 only: Ray would otherwise advertise the machine's interface
  address, and every part (head, nodes, driver) has to agree on the address, so the choice is made
  before Ray is imported (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, Ray's single-machine mode).
- ``--ray HOST:PORT`` (or ``auto``) joins a running cluster (``ray start --head``, the cluster launcher,
  KubeRay; docs/scale.md). Every node needs this package installed, as the driver has it.

Tasks are pure functions of their arguments (a scene index, a scenario) and return their results to the
driver, which alone writes files: no node needs a shared file system, a task retried after its worker
or node died gives the same result, and the driver writes each result as it arrives, so a killed
driver rerun with the same command resumes where the files end.
"""

from __future__ import annotations

import os
import socket
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from tqdm import tqdm

from infravla.errors import UserError

LOCAL = "local"
MAX_RETRIES = 3  # a task whose worker process or node dies runs again, up to this many times


class RayError(UserError):
    """Ray is missing, or its cluster cannot be reached."""


def _import_ray(local: bool):
    if local and "ray" not in sys.modules:
        # Ray's single-machine mode: its node address is the loopback one, so nothing listens elsewhere
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise RayError("--ray needs Ray: pip install 'infravla[ray]'") from None
    return ray


@contextmanager
def ray_cluster(address: str | None = LOCAL):
    """Ray connected for the duration of the block (module doc); an already connected Ray is used as it is
    (a test's cluster, a notebook's session) and left connected."""
    local = address in (None, "", LOCAL)
    check_address(address)
    ray = _import_ray(local)
    if ray.is_initialized():
        yield ray
        return
    kwargs = {"log_to_driver": False, "logging_level": "ERROR"}
    try:
        if local:
            ray.init(address=LOCAL, _node_ip_address="127.0.0.1", include_dashboard=False, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise RayError(f"--ray {address}: cannot connect to a Ray cluster: {str(e).splitlines()[0]}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def check_address(address: str | None, timeout_s: float = 5.0) -> None:
    """Ray is installed and a cluster's address answers (Ray itself retries for minutes before failing):
    a ``RayError`` naming what is wrong, before any work."""
    import importlib.util

    if importlib.util.find_spec("ray") is None:
        raise RayError("--ray needs Ray: pip install 'infravla[ray]'")
    if address in (None, "", LOCAL, "auto"):
        return
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RayError(f"--ray {address}: give HOST:PORT of a cluster's head (or auto, or nothing for a Ray here)")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise RayError(f"--ray {address}: cannot connect to a Ray cluster there: {e.strerror or e}") from None


def map_tasks(
    fn: Callable,
    items: list,
    *,
    num_cpus: float = 1.0,
    memory_mb: int | None = None,
) -> Iterator[tuple[int, object]]:
    """``fn(item)`` for every item as a Ray task (in a connected Ray, see ``ray_cluster``), yielded as
    ``(index, result)`` in the order they finish. Each task asks for ``num_cpus`` and ``memory_mb``; a
    task whose worker or node dies is retried, one that raises is not, and its error is raised here (a
    ``UserError`` as itself, so the CLI prints its one line)."""
    import ray
    from ray.exceptions import RayTaskError

    options = {"num_cpus": num_cpus, "max_retries": MAX_RETRIES, "retry_exceptions": False}
    if memory_mb:
        options["memory"] = int(memory_mb) * 2**20
    remote = ray.remote(**options)(fn)
    refs = {remote.remote(item): i for i, item in enumerate(items)}
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    result = ray.get(ref)
                except RayTaskError as e:
                    if isinstance(e.cause, UserError):
                        raise e.cause from None
                    raise
                yield refs[ref], result
    finally:
        for ref in pending:  # the driver stopped early (an error, Ctrl-C): stop what is still running
            ray.cancel(ref, force=True)


def run_tasks(fn: Callable, items: list, address: str | None, desc: str, progress: bool = True, **options) -> list:
    """``map_tasks`` in Ray at ``address`` (``ray_cluster``): the results in the order of ``items``, with a
    progress bar that moves as tasks finish."""
    results: list = [None] * len(items)
    with ray_cluster(address), tqdm(total=len(items), desc=desc, disable=not progress) as bar:
        for i, result in map_tasks(fn, items, **options):
            results[i] = result
            bar.update(1)
    return results


def node_id() -> str:
    """The Ray node a task runs on (for the summary: how many nodes took part)."""
    import ray

    return ray.get_runtime_context().get_node_id()
