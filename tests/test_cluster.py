"""Backends and sweeps: the local pool and Ray give the same result files, a worker that dies is
retried, a sequence that fails on every attempt is skipped with its error, sweeps apply their
constants. The Ray tests (marked ``ray``) start a local Ray of two CPUs once for the module."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import os
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.backend_factory import make_backend
from mtt_runtime.evaluation.datasets import Dataset, load_dataset
from mtt_runtime.evaluation.local_backend import LocalBackend
from mtt_runtime.evaluation.model_bundle import materialise, pack_folder
from mtt_runtime.evaluation.runner import run_dataset
from mtt_runtime.evaluation.suite import ensure_suite
from mtt_runtime.evaluation.sweep import constant_axes

HAS_RAY = importlib.util.find_spec("ray") is not None
requires_ray = pytest.mark.skipif(not HAS_RAY,
                                  reason="ray is not installed (pip install '.[cluster]')")
Box = tuple[float, float, float, float]


# -- trackers that fail on purpose ------------------------------------------------------------


class _StepTracker:
    """Moves its box one pixel right a frame; the process exits (or, with ``raises``, raises)
    on the third frame of the sequence that starts at ``victim``, while ``marker`` is absent
    (``always``: every time)."""

    def __init__(self, factory: Shaky) -> None:
        self.factory = factory
        self.box: Box = (0.0, 0.0, 1.0, 1.0)
        self.armed = False
        self.frames = 0

    def init(self, frame: np.ndarray, box: Box) -> None:
        self.box = box
        self.frames = 0
        self.armed = np.allclose(box, self.factory.victim)

    def update(self, frame: np.ndarray) -> Box:
        self.frames += 1
        marker = Path(self.factory.marker)
        if self.armed and self.frames == 3 and (self.factory.always or not marker.exists()):
            marker.touch()
            if self.factory.raises:
                raise RuntimeError("tracker fell over")
            os._exit(3)  # a worker dying mid-sequence, without any clean-up
        x, y, w, h = self.box
        self.box = (x + 1.0, y, w, h)
        return self.box


@dataclass(frozen=True)
class Shaky:
    marker: str
    victim: Box
    always: bool = False
    raises: bool = False
    name: str = "Shaky"

    def __call__(self) -> _StepTracker:
        return _StepTracker(self)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Dataset:
    return load_dataset(ensure_suite("tiny", tmp_path_factory.mktemp("cache")))


def _victim(dataset: Dataset) -> Box:
    return tuple(float(v) for v in dataset.by_name()["tiny_b"].ground_truth()[0])


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.txt"))}


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray for the module's Ray tests (started lazily: only where one runs)."""
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    # pytest imports this file as a top-level module Ray's workers cannot import: send its
    # classes by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    yield ray
    ray.shutdown()


def _ray_backend():
    from mtt_runtime.evaluation.ray_backend import RayBackend

    return RayBackend(workers=2)


# -- faults on the local pool (no Ray needed) -------------------------------------------------


def test_local_pool_retries_a_dead_worker_and_skips_a_twice_dead_sequence(
    tiny: Dataset, tmp_path: Path
) -> None:
    clean = run_dataset(tiny, Shaky(str(tmp_path / "unused"), (0, 0, 0, 0)), tmp_path / "clean",
                        workers=2, progress=False)
    assert not clean.skipped
    once = run_dataset(tiny, Shaky(str(tmp_path / "m1"), _victim(tiny)), tmp_path / "once",
                       workers=2, progress=False)
    assert (tmp_path / "m1").exists()  # it did die once
    assert not once.skipped and list(once) == ["tiny_a", "tiny_b"]
    assert _files(tmp_path / "once") == _files(tmp_path / "clean")

    twice = run_dataset(tiny, Shaky(str(tmp_path / "m2"), _victim(tiny), always=True),
                        tmp_path / "twice", workers=2, progress=False)
    assert list(twice) == ["tiny_a"]
    assert twice.skipped == {"tiny_b": "worker process died (exit code 3)"}
    assert _files(tmp_path / "twice") == {"tiny_a.txt": _files(tmp_path / "clean")["tiny_a.txt"]}


def test_a_sequence_that_raises_twice_is_skipped_and_the_summary_says_why(
    tiny: Dataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mtt_runtime.evaluation import cli

    victim = _victim(tiny)

    @dataclass(frozen=True)
    class ShakyMtt(Shaky):  # what mtt-eval reads of an MttFactory, on a fake tracker
        model_dir: str = ""
        constants: tuple = ()
        threads: int = 1
        precision: str = "fp32"

    def shaky_factory(model_dir: str, name: str, constants: tuple, threads: int,
                      precision: str) -> Shaky:
        return ShakyMtt(str(tmp_path / "marker"), victim, always=True, raises=True, name=name,
                        model_dir=model_dir, constants=constants, threads=threads,
                        precision=precision)

    monkeypatch.setattr(cli, "MttFactory", shaky_factory)
    model = tmp_path / "model"
    model.mkdir()
    (model / "manifest.json").write_text("{}")  # only looked for: the tracker is fake
    out = tmp_path / "out"
    cli.eval_main.main([str(tiny.root), "--model", str(model), "--workers", "1", "--out",
                        str(out), "--no-plots", "--quiet"], standalone_mode=False)
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["sequences"]) == {"tiny_a"}
    assert summary["skipped"] == {
        "tiny_b": "failed on every attempt: RuntimeError: tracker fell over"}
    assert summary["overall"]["sequences"] == 1


# -- Ray --------------------------------------------------------------------------------------


@pytest.mark.ray
@requires_ray
def test_ray_results_are_byte_identical_to_the_local_pool(
    ray_session, small_model_dir: Path, tiny: Dataset, tmp_path: Path
) -> None:
    from mtt_runtime.evaluation.cli import eval_main

    common = [str(tiny.root), "--model", str(small_model_dir), "--workers", "2", "--no-plots"]
    eval_main.main([*common, "--out", str(tmp_path / "local")], standalone_mode=False)
    eval_main.main([*common, "--out", str(tmp_path / "ray"), "--backend", "ray"],
                   standalone_mode=False)
    local = _files(tmp_path / "local" / "results")
    assert set(local) == {"tiny_a.txt", "tiny_b.txt"}
    assert _files(tmp_path / "ray" / "results") == local
    summaries = [json.loads((tmp_path / k / "summary.json").read_text()) for k in ("local", "ray")]
    assert summaries[1]["backend"] == "ray" and summaries[1]["workers"] == 2
    for key in ("overall", "sequences", "attributes", "skipped", "memory_update_rate"):
        assert summaries[0][key] == summaries[1][key], key


@pytest.mark.ray
@requires_ray
def test_ray_retries_a_killed_task_and_skips_one_killed_twice(
    ray_session, tiny: Dataset, tmp_path: Path
) -> None:
    clean = tmp_path / "clean"
    run_dataset(tiny, Shaky(str(tmp_path / "unused"), (0, 0, 0, 0)), clean, workers=1,
                progress=False)
    once = run_dataset(tiny, Shaky(str(tmp_path / "m1"), _victim(tiny)), tmp_path / "once",
                       backend=_ray_backend(), progress=False)
    assert (tmp_path / "m1").exists()  # its first attempt died
    assert not once.skipped and list(once) == ["tiny_a", "tiny_b"]
    assert _files(tmp_path / "once") == _files(clean)

    twice = run_dataset(tiny, Shaky(str(tmp_path / "m2"), _victim(tiny), always=True),
                        tmp_path / "twice", backend=_ray_backend(), progress=False)
    assert list(twice) == ["tiny_a"] and set(twice.skipped) == {"tiny_b"}
    error = twice.skipped["tiny_b"]
    assert "\n" not in error and "Worker" in error  # Ray's own word for it, in one line


def test_without_ray_the_ray_backend_is_a_one_line_error_naming_the_extra(
    tmp_path: Path
) -> None:
    script = textwrap.dedent("""
        import sys
        sys.modules["ray"] = None  # import ray -> ImportError, as where it is not installed
        from mtt_runtime.evaluation.cli import eval_main
        eval_main(["--suite", "tiny", "--backend", "ray", "--out", sys.argv[1]])
    """)
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert lines == ["mtt-eval: error: --backend ray needs Ray, which is not installed: "
                     "pip install 'mtt[cluster]'"]
    assert not (tmp_path / "out").exists()  # nothing was started


def test_address_without_ray_backend_is_refused() -> None:
    with pytest.raises(InputError, match="--address is for --backend ray"):
        make_backend("local", None, "127.0.0.1:6380")


@requires_ray
def test_an_address_where_no_head_listens_fails_at_once_in_one_line() -> None:
    import socket

    from mtt_runtime.evaluation.ray_backend import ClusterError

    with socket.socket() as probe:  # a port that was free a moment ago
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    with pytest.raises(ClusterError) as caught:
        make_backend("ray", None, f"127.0.0.1:{port}")
    assert str(caught.value).startswith(f"--address 127.0.0.1:{port}: no Ray head answers")
    assert f"ray start --head --port {port}" in str(caught.value)
    with pytest.raises(ClusterError, match="expected HOST:PORT"):
        make_backend("ray", None, "head-node")



@contextlib.contextmanager
def _listener(reply: bytes | None) -> Iterator[str]:
    """HOST:PORT of a TCP server that is no Ray head: it accepts, then sends ``reply`` (None:
    nothing) and keeps the connection open."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    held: list[socket.socket] = []

    def serve() -> None:
        with contextlib.suppress(OSError):
            while True:
                conn, _ = server.accept()
                held.append(conn)
                if reply is not None:
                    conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    try:
        yield f"127.0.0.1:{server.getsockname()[1]}"
    finally:
        server.close()
        for conn in held:
            conn.close()


@pytest.mark.parametrize("reply, why", [
    (None, "no gRPC answer within 1 s"),
    (b"HTTP/1.1 400 Bad Request\r\n\r\n", "it does not speak gRPC"),
])
def test_a_port_that_is_no_ray_head_fails_at_once_in_one_line(reply: bytes | None,
                                                              why: str) -> None:
    import time

    from mtt_runtime.evaluation.ray_backend import ClusterError, check_address

    with _listener(reply) as address:
        start = time.monotonic()
        with pytest.raises(ClusterError) as caught:
            check_address(address, timeout=1.0)
        assert time.monotonic() - start < 3.0
    assert str(caught.value) == (
        f"--address {address}: something listens there but it is not a Ray head ({why}); "
        "give the head's address (its ray start --head --port)")


@requires_ray
def test_mtt_eval_at_a_port_that_is_no_ray_head_stops_in_seconds(tmp_path: Path) -> None:
    with _listener(None) as address:
        done = subprocess.run(
            [sys.executable, "-c", "from mtt_runtime.evaluation.cli import eval_main; "
             "eval_main()", "--suite", "tiny", "--cache", str(tmp_path / "cache"),
             "--backend", "ray", "--address", address, "--out", str(tmp_path / "out")],
            capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.splitlines() == [
        f"mtt-eval: error: --address {address}: something listens there but it is not a Ray "
        "head (no gRPC answer within 5 s); give the head's address (its ray start --head "
        "--port)"]


def test_an_address_whose_port_is_out_of_range_says_so() -> None:
    from mtt_runtime.evaluation.ray_backend import ClusterError, check_address

    for port in ("99999", "0"):
        with pytest.raises(ClusterError) as caught:
            check_address(f"127.0.0.1:{port}")
        assert str(caught.value) == (
            f"--address 127.0.0.1:{port}: port {port} is out of range (1-65535)")


@pytest.mark.ray
@requires_ray
def test_a_ray_head_passes_the_address_check(ray_session) -> None:
    from mtt_runtime.evaluation.ray_backend import check_address

    check_address(ray_session.get_runtime_context().gcs_address, timeout=5.0)


_STOPPED_RUN = textwrap.dedent("""
    import sys, time
    from dataclasses import dataclass
    from pathlib import Path

    import numpy as np

    from mtt_runtime.evaluation.datasets import load_dataset
    from mtt_runtime.evaluation.ray_backend import RayBackend
    from mtt_runtime.evaluation.runner import run_dataset
    from mtt_runtime.frontends.cli_support import user_errors

    class Tracker:  # quick on the first sequence, then as slow as a stuck one
        def __init__(self, slow_box):
            self.slow_box = slow_box

        def init(self, frame, box):
            self.box, self.slow = box, bool(np.allclose(box, self.slow_box))

        def update(self, frame):
            if self.slow:
                time.sleep(10)
            return self.box

    @dataclass(frozen=True)
    class Factory:
        slow_box: tuple
        name: str = "Stopped"

        def __call__(self):
            return Tracker(self.slow_box)

    @user_errors("stopped")
    def main(root, out):
        dataset = load_dataset(root)
        slow = tuple(float(v) for v in dataset.by_name()["tiny_b"].ground_truth()[0])
        run_dataset(dataset, Factory(slow), Path(out), backend=RayBackend(workers=1),
                    progress=False)

    if sys.argv[3:] == ["during-init"]:  # Ctrl-C once Ray's processes run, before it connects
        import os, signal
        from ray._private.node import Node

        started = Node.start_ray_processes

        def start_then_stop(self):
            started(self)
            os.kill(os.getpid(), signal.SIGINT)

        Node.start_ray_processes = start_then_stop
    main(sys.argv[1], sys.argv[2])
""")


def _session_processes(sid: int) -> list[str]:
    """The command names of the live processes of session ``sid``."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        fields = text[text.rindex(")") + 2:].split()
        if fields[0] != "Z" and int(fields[3]) == sid:
            found.append(text[text.index("(") + 1:text.rindex(")")])
    return found


@pytest.mark.ray
@requires_ray
@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")
@pytest.mark.parametrize("stop, code, line", [
    ("SIGINT", 130, "stopped: interrupted"),  # Ctrl-C: to the whole process group
    ("SIGTERM", 143, "stopped: terminated"),
])
def test_a_stopped_ray_run_ends_its_ray_and_keeps_the_results_written(
    tiny: Dataset, tmp_path: Path, stop: str, code: int, line: str
) -> None:
    import signal
    import time

    script = tmp_path / "stopped.py"
    script.write_text(_STOPPED_RUN)
    out = tmp_path / "out"
    child = subprocess.Popen([sys.executable, str(script), str(tiny.root), str(out)],
                             stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (out / "tiny_a.txt").exists():  # the first sequence done, the second stuck
            assert child.poll() is None and time.monotonic() < deadline, "run did not start"
            time.sleep(0.2)
        time.sleep(1.0)
        if stop == "SIGINT":
            os.killpg(child.pid, signal.SIGINT)
        else:
            child.send_signal(signal.SIGTERM)
        _, stderr = child.communicate(timeout=60)
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
    assert child.returncode == code, stderr
    assert stderr.splitlines()[-1] == line, stderr
    for noise in ("Traceback", "SIGTERM received", "logging.cc"):
        assert noise not in stderr, stderr
    assert sorted(p.name for p in out.iterdir()) == ["tiny_a.txt"]
    deadline = time.monotonic() + 15
    while _session_processes(child.pid) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert _session_processes(child.pid) == []


@pytest.mark.ray
@requires_ray
@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="needs /proc")
def test_ctrl_c_while_ray_starts_ends_the_ray_it_started(tiny: Dataset, tmp_path: Path) -> None:
    import time

    script = tmp_path / "stopped.py"
    script.write_text(_STOPPED_RUN)
    out = tmp_path / "out"
    child = subprocess.Popen([sys.executable, str(script), str(tiny.root), str(out),
                              "during-init"], stderr=subprocess.PIPE, text=True,
                             start_new_session=True)
    _, stderr = child.communicate(timeout=120)
    assert child.returncode == 130, stderr
    assert stderr.splitlines()[-1] == "stopped: interrupted", stderr
    assert "Traceback" not in stderr, stderr
    assert not list(out.glob("*.txt"))
    deadline = time.monotonic() + 15
    while _session_processes(child.pid) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert _session_processes(child.pid) == []

# -- the model folder on its way to the workers -----------------------------------------------


def test_model_bundle_is_laid_out_once_per_digest(tmp_path: Path) -> None:
    model = tmp_path / "model"
    (model / "sub").mkdir(parents=True)
    (model / "manifest.json").write_text("{}")
    (model / "sub" / "graph.onnx").write_bytes(bytes(range(256)) * 10)
    bundle = pack_folder(model)
    fetched = []

    def fetch():
        fetched.append(1)
        return bundle

    cache = tmp_path / "cache"
    first = materialise(bundle.digest, fetch, cache)
    assert (first / "sub" / "graph.onnx").read_bytes() == bytes(range(256)) * 10
    assert (first / "manifest.json").read_text() == "{}"
    assert materialise(bundle.digest, fetch, cache) == first and len(fetched) == 1
    (model / "manifest.json").write_text('{"changed": 1}')
    changed = pack_folder(model)
    assert changed.digest != bundle.digest  # other bytes, another folder: never a stale copy
    assert sorted(p.name for p in cache.iterdir()) == [bundle.digest]  # no staging left


# -- sweeps -----------------------------------------------------------------------------------


def test_mtt_eval_refuses_several_values_without_sweep(tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-m", "mtt_runtime.evaluation.cli", "--suite", "tiny",
                           "--constant", "lr=0.1,0.2", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1] == (
        "mtt-eval: error: --constant lr: several values need --sweep")


def test_a_precision_axis_gives_each_point_its_engine(tmp_path: Path) -> None:
    from mtt_runtime.evaluation.sweep import grid_points, model_axis, precision_axis

    axes = [model_axis([tmp_path / "m"]), *constant_axes(["lr=0.1,0.2"]),
            precision_axis("fp32,int8")]
    points = grid_points(axes, tmp_path / "out", threads=2)
    assert [(p.factory.precision, dict(p.factory.constants)) for p in points] == [
        ("fp32", {"lr": 0.1}), ("int8", {"lr": 0.1}), ("fp32", {"lr": 0.2}),
        ("int8", {"lr": 0.2})]
    assert len({p.results_dir for p in points}) == 4 and all(p.factory.threads == 2
                                                             for p in points)
    with pytest.raises(InputError, match="not a precision"):
        precision_axis("fp32,fp16")
    with pytest.raises(InputError, match="each precision once"):
        precision_axis("fp32,fp32")
    done = subprocess.run([sys.executable, "-m", "mtt_runtime.evaluation.cli", "--suite", "tiny",
                           "--precision", "fp32,bf16", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and done.stderr.strip().splitlines()[-1] == (
        "mtt-eval: error: --precision: several precisions need --sweep")


def test_tracker_takes_constant_overrides(small_model_dir: Path) -> None:
    from mtt_runtime.tracker import Tracker

    tracker = Tracker(small_model_dir, tau=2.5, constants={"lr": 0.05, "penalty_k": 0.2})
    assert (tracker.constants.tau, tracker.constants.lr, tracker.constants.penalty_k) == (
        2.5, 0.05, 0.2)
    with pytest.raises(ValueError, match="not a tunable constant: score_size"):
        Tracker(small_model_dir, constants={"score_size": 9})


def test_sweep_applies_each_constant_and_matches_a_single_run(
    small_model_dir: Path, tiny: Dataset, tmp_path: Path
) -> None:
    from mtt_runtime.evaluation.cli import eval_main

    common = [str(tiny.root), "--model", str(small_model_dir), "--workers", "2", "--quiet"]
    # -1e6: below every confidence (the rule fires on every frame); 1e6: above every one.
    eval_main.main([*common, "--sweep", "--constant", "tau=-1e6,1e6", "--constant",
                    "lr=0.1", "--out", str(tmp_path / "sweep")], standalone_mode=False)
    document = json.loads((tmp_path / "sweep" / "sweep.json").read_text())
    rates = {p["settings"]["tau"]: p["memory_update_rate"] for p in document["points"]}
    assert rates == {"-1e6": 1.0, "1e6": 0.0}
    table = (tmp_path / "sweep" / "sweep.md").read_text()
    assert table.count("\n| -1e6 |") == 1 and table.count("\n| 1e6 |") == 1
    eval_main.main([*common, "--constant", "tau=-1e6", "--constant", "lr=0.1", "--no-plots",
                    "--out", str(tmp_path / "single")], standalone_mode=False)
    assert _files(tmp_path / "sweep" / "tau=-1e6" / "results") == _files(
        tmp_path / "single" / "results")
    summary = json.loads((tmp_path / "single" / "summary.json").read_text())
    assert summary["constants"] == {"tau": -1e6, "lr": 0.1}
    assert summary["memory_update_rate"] == 1.0
    assert _files(tmp_path / "sweep" / "tau=1e6" / "results") != _files(
        tmp_path / "single" / "results")


@pytest.mark.ray
@requires_ray
def test_sweep_on_ray_matches_the_local_pool(
    ray_session, small_model_dir: Path, tiny: Dataset, tmp_path: Path
) -> None:
    from mtt_runtime.evaluation.sweep import grid_points, model_axis, run_sweep

    axes = [model_axis([small_model_dir]), *constant_axes(["tau=-1e6,1e6"])]
    local = run_sweep(tiny, grid_points(axes, tmp_path / "local"), LocalBackend(2), False)
    ray = run_sweep(tiny, grid_points(axes, tmp_path / "ray"), _ray_backend(), False)
    for a, b in zip(local, ray, strict=True):
        assert _files(a.point.results_dir) == _files(b.point.results_dir)
        assert a.evaluation.overall.scores() == b.evaluation.overall.scores()


@pytest.mark.ray
@requires_ray
def test_a_node_that_cannot_see_the_dataset_stops_the_run_in_one_line(
    ray_session, tiny: Dataset, tmp_path: Path
) -> None:
    import dataclasses

    gone = dataclasses.replace(tiny.sequences[0], source=tmp_path / "elsewhere" / "img")
    dataset = dataclasses.replace(tiny, sequences=(gone,))
    with pytest.raises(InputError, match="not found on node .*same path"):
        run_dataset(dataset, Shaky(str(tmp_path / "m"), (0, 0, 0, 0)), tmp_path / "out",
                    backend=_ray_backend(), progress=False)
