"""The Ray backend: each sequence is a Ray task, on a local Ray started for the run or on a
running cluster (``address``, HOST:PORT of its head).

The model folder goes into Ray's object store once per run (:mod:`.model_bundle`); each node
fetches it once and lays it out under its temp folder, named by its digest. The dataset's
frames do not travel: every node reads them at the path the driver gives (a shared file system),
and a node that cannot see them stops the run with a one-line error.

Faults: Ray retries a task whose worker died and one that raised (``max_retries``,
``retry_exceptions``), so it runs :data:`ATTEMPTS` times at most; the user's errors
(:class:`MttError`) come back as values instead, so Ray does not retry what would fail again.
Progress: workers send their frame counts to a small actor the driver reads a few times a
second.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import socket
import threading
import time
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mtt_runtime.errors import InputError, MttError

from .backend import (
    ATTEMPTS,
    Task,
    TaskEvents,
    TrackerCache,
    check_factories,
    default_workers,
    describe_failure,
)
from .model_bundle import FolderBundle, materialise, pack_folder
from .tracking import SequenceTracker, TrackerFactory

EXTRA_HINT = "pip install 'mtt[cluster]'"
_POLL_S = 0.25
# Ray itself keeps retrying an address where nothing listens for minutes; a plain TCP
# connection says so in seconds.
_PROBE_S = 5.0


class ClusterError(MttError):
    """Ray missing, or a cluster that cannot be reached; one line."""


class NotOnNodeError(InputError):
    """A node that cannot read the dataset: every sequence would fail there, so the run stops."""


def import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ClusterError(f"--backend ray needs Ray, which is not installed: {EXTRA_HINT}") \
            from None
    return ray


# -- in a Ray worker process ------------------------------------------------------------------

# Kept between the tasks a Ray worker runs, as a pool worker keeps its tracker.
_CACHE = TrackerCache()


def _track(factory: TrackerFactory, key: str, bundle: tuple[str, list[Any]] | None,
           task: Task, sink: Any) -> tuple[str, Any]:
    """One task on a Ray worker: ("done", SequenceRun) or ("user_error", MttError); any other
    exception is raised for Ray to retry."""
    import cv2
    import ray

    # One CPU per task, as a pool worker: so the FPS it reports is one core's.
    cv2.setNumThreads(1)
    source = Path(task.sequence.source)
    if not source.exists():
        return ("user_error", NotOnNodeError(
            f"{source}: not found on node {socket.gethostname()}; with --backend ray every node "
            "reads the dataset at the same path (a shared file system)"))

    def build() -> SequenceTracker:
        if bundle is None:
            return factory()
        digest, (ref,) = bundle
        folder = materialise(digest, lambda: ray.get(ref))
        return factory.at_folder(str(folder))()  # type: ignore[attr-defined]

    def report(frames: int) -> None:
        sink.report.remote(task.key, frames)

    try:
        return ("done", _CACHE.run(key, build, task.sequence, report))
    except MttError as exc:
        return ("user_error", exc)


class _FrameSink:
    """Frames tracked so far per task key, since the driver last asked."""

    def __init__(self) -> None:
        self._counts: dict[int, int] = {}

    def report(self, key: int, frames: int) -> None:
        self._counts[key] = frames

    def take(self) -> dict[int, int]:
        counts, self._counts = self._counts, {}
        return counts


# -- in the driver ----------------------------------------------------------------------------


def check_address(address: str, timeout: float = _PROBE_S) -> None:
    """One-line ClusterError unless ``address`` is HOST:PORT and a gRPC server (a Ray head's
    GCS) answers there within ``timeout`` seconds: something that accepts the connection but
    says nothing (or not HTTP/2) is no Ray head, and Ray itself would wait on it for minutes."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ClusterError(f"--address {address}: expected HOST:PORT (the head's --port)")
    if not 1 <= int(port) <= 65535:
        raise ClusterError(f"--address {address}: port {int(port)} is out of range (1-65535)")
    deadline = time.monotonic() + timeout
    try:
        connection = socket.create_connection((host.strip("[]"), int(port)), timeout=timeout)
    except OSError as exc:
        raise ClusterError(
            f"--address {address}: no Ray head answers there ({exc.strerror or exc}); start "
            f"one with: ray start --head --port {port}") from None
    with connection:
        answer = _http2_settings(connection, deadline, timeout)
    if answer is not None:
        raise ClusterError(
            f"--address {address}: something listens there but it is not a Ray head ({answer}); "
            f"give the head's address (its ray start --head --port)")


# HTTP/2's client connection preface and an empty SETTINGS frame: a gRPC server (Ray's GCS)
# answers with a SETTINGS frame of its own (frame type 4).
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
_H2_SETTINGS = 4


def _http2_settings(connection: socket.socket, deadline: float, timeout: float) -> str | None:
    """None where the peer answers HTTP/2's preface with a SETTINGS frame before ``deadline``,
    else what it did instead (a few words)."""
    header = b""
    try:
        connection.settimeout(max(deadline - time.monotonic(), 0.01))
        connection.sendall(_H2_PREFACE)
        while len(header) < 9:
            connection.settimeout(max(deadline - time.monotonic(), 0.01))
            chunk = connection.recv(9 - len(header))
            if not chunk:
                return "it closed the connection"
            header += chunk
    except TimeoutError:
        return f"no gRPC answer within {timeout:g} s"
    except OSError as exc:
        return f"the connection failed: {exc.strerror or exc}"
    return None if header[3] == _H2_SETTINGS else "it does not speak gRPC"


_STOPS = (signal.SIGINT, signal.SIGTERM)
# Ray's switch (read when this process connects) for the native failure-signal handler.
_NATIVE_HANDLER = "RAY_DISABLE_FAILURE_SIGNAL_HANDLER"


class _HeldSignals:
    """Signals recorded instead of acted on inside the block, then handed to the handlers
    there were before: by :meth:`deliver` at a point of the caller's choosing, or when the
    block ends without an exception (one that ends it wins; what was held is dropped).

    Ray's calls must not be interrupted: Ray stopped half-way through ``ray.init`` or
    ``ray.shutdown`` leaves its processes running or crashes the interpreter on its way out,
    and an exception other than KeyboardInterrupt raised by a handler inside Ray's own code
    (``ray.wait``) comes out as a SystemError. ``ray.init`` would also install handlers of its
    own for SIGTERM (``sys.exit``, and a native one that prints a backtrace on stderr): the
    block keeps the ones there were, and this process (not Ray's workers) goes without Ray's
    native crash backtraces."""

    def __init__(self, ray: Any, signals: Sequence[int]) -> None:
        self.ray = ray
        self.signals = tuple(signals)
        self.held: list[int] = []
        self.before: dict[int, Any] = {}
        self._ray_sets: Any = None
        self._ray_native: Any = None

    def __enter__(self) -> _HeldSignals:
        if threading.current_thread() is not threading.main_thread():
            return self
        for signum in self.signals:
            self.before[signum] = signal.signal(signum, self._record)
        private = getattr(self.ray, "_private", None)
        utils = getattr(private, "utils", None)
        self._ray_sets = getattr(utils, "set_sigterm_handler", None)
        if self._ray_sets is not None:
            utils.set_sigterm_handler = lambda handler: None  # type: ignore[union-attr]
        constants = getattr(private, "ray_constants", None)
        self._ray_native = getattr(constants, _NATIVE_HANDLER, None)
        if self._ray_native is not None:
            setattr(constants, _NATIVE_HANDLER, True)
        return self

    def _record(self, signum: int, frame: object) -> None:
        self.held.append(signum)

    def deliver(self) -> None:
        """Each signal held so far, once, to its earlier handler (KeyboardInterrupt for
        SIGINT, the command's exception for SIGTERM; the default action where there was
        none)."""
        held, self.held = list(dict.fromkeys(self.held)), []
        for signum in held:
            handler = self.before.get(signum)
            if callable(handler):
                handler(signum, None)
            elif handler != signal.SIG_IGN:
                signal.signal(signum, signal.SIG_DFL)
                signal.raise_signal(signum)

    def __exit__(self, kind: type[BaseException] | None, *rest: object) -> None:
        if not self.before:
            return
        if self._ray_sets is not None:
            self.ray._private.utils.set_sigterm_handler = self._ray_sets
        if self._ray_native is not None:
            setattr(self.ray._private.ray_constants, _NATIVE_HANDLER, self._ray_native)
        for signum, handler in self.before.items():
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)
        if kind is None:
            self.deliver()


def _shipped(factory: TrackerFactory) -> str | None:
    folder = getattr(factory, "shipped_folder", None)
    return folder() if callable(folder) else None


class RayBackend:
    """Tasks on Ray: a local instance of ``workers`` CPUs started for the run (default: one per
    core), or the cluster at ``address`` (``workers`` then caps the tasks in flight)."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None,
                 attempts: int = ATTEMPTS) -> None:
        self.ray = import_ray()
        if address:
            check_address(address)
        self.workers = workers
        self.address = address
        self.attempts = attempts

    def describe(self) -> dict[str, object]:
        return {"backend": self.name, "ray_address": self.address, "ray": self.ray.__version__}

    @contextlib.contextmanager
    def _session(self) -> Iterator[None]:
        """Ray for the run: one already initialised in this process is used and left running;
        one this run starts or joins is shut down (left, for a cluster) after it, also when
        the run is stopped (Ctrl-C, SIGTERM)."""
        ray = self.ray
        if ray.is_initialized():
            yield
            return
        options: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.WARNING}
        try:
            with _HeldSignals(ray, _STOPS):
                if self.address:
                    try:
                        ray.init(address=self.address, **options)
                    except (ConnectionError, ValueError, RuntimeError) as exc:
                        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                        raise ClusterError(f"--address {self.address}: cannot join a Ray "
                                           f"cluster there ({first})") from None
                else:
                    # "local": a fresh instance even where another one runs on this machine.
                    ray.init(address="local", num_cpus=self.workers or default_workers(),
                             include_dashboard=False, **options)
            yield
        finally:
            with _HeldSignals(ray, _STOPS):
                ray.shutdown()  # also what a failed ray.init had started

    def run(self, factories: Sequence[TrackerFactory], tasks: Sequence[Task],
            events: TaskEvents) -> int:
        check_factories(factories)
        with self._session():
            return self._run(factories, tasks, events)

    def _run(self, factories: Sequence[TrackerFactory], tasks: Sequence[Task],
             events: TaskEvents) -> int:
        # SIGTERM is acted on between Ray's calls (it would not come out of one whole).
        with _HeldSignals(self.ray, (signal.SIGTERM,)) as stops:
            return self._dispatch(factories, tasks, events, stops)

    def _dispatch(self, factories: Sequence[TrackerFactory], tasks: Sequence[Task],
                  events: TaskEvents, stops: _HeldSignals) -> int:
        ray = self.ray
        bundles: dict[str, tuple[str, list[Any]]] = {}
        shipped: list[tuple[str, list[Any]] | None] = []
        for factory in factories:
            folder = _shipped(factory)
            if folder is not None and folder not in bundles:
                bundle: FolderBundle = pack_folder(folder)
                # In a list, so Ray passes the reference and a worker fetches it only when its
                # node has no copy yet.
                bundles[folder] = (bundle.digest, [ray.put(bundle)])
            shipped.append(bundles[folder] if folder is not None else None)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        dispatch = _Dispatch(
            ray=ray,
            remote=ray.remote(num_cpus=1, max_retries=self.attempts - 1,
                              retry_exceptions=True)(_track),
            sink=ray.remote(num_cpus=0)(_FrameSink).remote(),
            factories=list(factories),
            shipped=shipped,
            events=events,
            limit=max(1, min(self.workers or cpus, cpus, len(tasks))),
            waiting=list(reversed(tasks)),
            by_key={t.key: t for t in tasks},
            stops=stops,
        )
        try:
            dispatch.run()
        except BaseException:
            dispatch.cancel()
            raise
        return dispatch.limit


@dataclass
class _Dispatch:
    """The driver's side of one run: at most ``limit`` tasks in flight, results and frame
    counts handed to ``events`` as they come."""

    ray: Any
    remote: Any
    sink: Any
    factories: list[TrackerFactory]
    shipped: list[tuple[str, list[Any]] | None]
    events: TaskEvents
    limit: int
    waiting: list[Task]  # next task last
    by_key: dict[int, Task]
    stops: _HeldSignals | None = None  # delivered between Ray's calls
    pending: dict[Any, Task] = field(default_factory=dict)
    # Tracker keys of this run, unique in workers that outlive it (a cluster's).
    run_id: str = field(default_factory=lambda: uuid.uuid4().hex[:8])

    def run(self) -> None:
        last_poll = 0.0
        while self.waiting or self.pending:
            if self.stops is not None:
                self.stops.deliver()
            while self.waiting and len(self.pending) < self.limit:
                task = self.waiting.pop()
                ref = self.remote.remote(self.factories[task.factory],
                                         f"{self.run_id}-{task.factory}",
                                         self.shipped[task.factory], task, self.sink)
                self.pending[ref] = task
            ready, _ = self.ray.wait(list(self.pending), num_returns=1, timeout=_POLL_S)
            if time.monotonic() - last_poll >= _POLL_S:
                for key, count in self.ray.get(self.sink.take.remote()).items():
                    self.events.frames(self.by_key[key], count)
                last_poll = time.monotonic()
            for ref in ready:
                self._collect(self.pending.pop(ref), ref)

    def _collect(self, task: Task, ref: Any) -> None:
        exceptions = self.ray.exceptions
        try:
            kind, value = self.ray.get(ref)
        except exceptions.RayTaskError as exc:  # it raised on its last attempt
            cause = getattr(exc, "cause", None)
            self.events.failed(task, describe_failure(cause if cause is not None else exc))
            return
        except exceptions.RayError as exc:  # its worker died on its last attempt
            self.events.failed(task, describe_failure(exc))
            return
        if isinstance(value, NotOnNodeError):
            raise value
        if kind == "user_error":  # not retried: it would fail the same way again
            self.events.failed(task, str(value))
            return
        self.events.done(task, value)

    def cancel(self) -> None:
        """Stop what is still in flight: a joined cluster would finish it for nobody."""
        for ref in self.pending:
            with contextlib.suppress(Exception):
                self.ray.cancel(ref, force=True)
