"""Where a batch's clips run: a pool of local processes, or the tasks of a Ray cluster.

Both run :func:`stream_cari.batch.run_task` (a clip, or a segment of one) a
task per worker and hand back a :class:`~stream_cari.batch.TaskResult` as
each ends; a task whose worker dies or raises fails its clip alone. Neither
has a scheduler of its own: the local pool is :mod:`concurrent.futures`
threads each starting one :mod:`multiprocessing` process, Ray places its
tasks by their declared resources.

A worker runs a clip's job as ``stream-cari process`` does (one thread for
BLAS and OpenCV, none of llvmpipe's), on its share of the cores
(:func:`~stream_cari.threads.share_cores`: a local worker gets the cores over
the workers, a Ray task the one CPU it declares), by which the encoder and
the decoder size their threads, so that many workers do not oversubscribe
the machine. Where that share gives x264 as many threads as ``process``
(one on up to three cores a worker) the output is the same file. A pool of as
many workers as cores keeps the cores busy where one job alone leaves them
idle at times (waiting on the encoder, the decoder, its start).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from types import ModuleType

from stream_cari.batch import BatchTask, FrameCounts, TaskResult, remove_leftovers, run_task
from stream_cari.errors import InputError, StreamCariError
from stream_cari.job_driver import Progress
from stream_cari.threads import share_cores, signal_when_parent_dies, usable_cores

log = logging.getLogger(__name__)

#: How often the running clips' frame counts are read (and, on Ray, sent), in seconds.
POLL_S = 0.5
#: How long a Ray address may take to answer before it is refused (``ray.init`` itself waits minutes).
RAY_CONNECT_TIMEOUT_S = 5.0
#: How long clips cancelled by an interrupt get to drop their outputs before the cluster is left.
RAY_CANCEL_WAIT_S = 10.0
#: A clip's outcome as a worker sends it back: status, the job's report, the error.
Outcome = tuple[str, dict | None, str | None]


def _outcome(task: BatchTask, progress: Progress) -> Outcome:
    """Run one task; whatever goes wrong in it is its clip's failure, not the batch's."""
    try:
        return "done", run_task(task, progress), None
    except StreamCariError as exc:
        return "failed", None, str(exc)
    except KeyboardInterrupt:
        return "interrupted", None, None
    except Exception as exc:  # a bug met by one input fails that clip, and the batch goes on
        log.exception("%s failed", task.clip.name)
        return "failed", None, f"{type(exc).__name__}: {exc}"


def _remove_leftovers(task: BatchTask) -> None:
    for removed in remove_leftovers(task):
        log.info("removed %s, left by a worker that died", removed)


def _died(exit_code: int | None) -> str:
    if exit_code is not None and exit_code < 0:
        try:
            return f"its worker was killed by {signal.Signals(-exit_code).name}"
        except ValueError:
            pass
    return f"its worker ended without a result (exit status {exit_code})"


def _interrupt_once(signum, frame) -> None:
    """A worker's SIGINT or SIGTERM: interrupt the clip once; a second signal (Ctrl-C reaches the
    workers, and the batch then stops them too) would interrupt the dropping of its output. It is
    taken and let go rather than ignored: one already pending as the handler changes is still handled."""
    signal.signal(signal.SIGINT, _already_interrupted)
    signal.signal(signal.SIGTERM, _already_interrupted)
    raise KeyboardInterrupt


def _already_interrupted(signum, frame) -> None:
    """A signal after the one that interrupted the worker: it is stopping already."""


def _stop_with_the_batch() -> None:
    """Have this worker get SIGTERM (and so drop its output) should the batch die outright: otherwise it
    would go on writing, and a rerun started meanwhile would work beside it (Linux only)."""
    signal_when_parent_dies(signal.SIGTERM)
    batch = multiprocessing.parent_process()
    if batch is not None and os.getppid() != batch.pid:  # the batch died before the tie was made
        raise KeyboardInterrupt


def _local_worker(task: BatchTask, cores: int, counts, results) -> None:
    """A local worker process: one task on ``cores`` cores, its frame counts into the shared ``counts``
    (done, expected), its outcome back through the pipe ``results``."""
    # A batch that ignores Ctrl-C (started in the background, under nohup) has workers that ignore it too.
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        signal.signal(signal.SIGINT, _interrupt_once)
    signal.signal(signal.SIGTERM, _interrupt_once)
    _stop_with_the_batch()
    share_cores(cores)

    def progress(done: int, expected: int, elapsed_s: float) -> None:
        counts[0], counts[1] = done, expected

    outcome = _outcome(task, progress)
    try:
        results.send(outcome)
    except OSError:  # the batch died (the worker was stopped with it): there is no one to tell
        return
    results.close()


class LocalPool:
    """``workers`` clips at a time on this machine, each in a process of its own.

    A process a clip, started fresh (spawned, not forked: the parent may
    hold threads and an OpenGL context): a worker that crashes or is killed
    takes nothing but its clip with it, and what it left under temporary
    names is removed.

    Parameters
    ----------
    workers : int, optional
        Clips at a time (default: one per core).
    """

    name = "local"
    address = None

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers or usable_cores()
        #: Each worker's share of the cores, by which its encoder and decoder size their threads.
        self.cores_each = max(1, usable_cores() // self.workers)

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, *exc_info) -> None:
        return None

    def run(self, tasks: list[BatchTask], on_frames: Callable[[FrameCounts], None]) -> Iterator[TaskResult]:
        """Each task's result as it ends (see :class:`~stream_cari.batch.Engine`)."""
        context = multiprocessing.get_context("spawn")
        stopping = threading.Event()
        running: dict[int, tuple[multiprocessing.process.BaseProcess, object]] = {}
        threads = ThreadPoolExecutor(self.workers, thread_name_prefix="stream-cari-batch")
        pending = {threads.submit(self._one_task, context, task, running, stopping) for task in tasks}
        try:
            while pending:
                ended, pending = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
                # The ended ones first: their frames count as done before the running ones are shown.
                for future in ended:
                    yield future.result()
                on_frames({index: (counts[0], counts[1]) for index, (_, counts) in list(running.items())})
        finally:
            # Interrupted, or the caller stopped reading: no clip starts, the running ones are told to stop
            # (SIGTERM, which a worker takes as Ctrl-C: its outputs are dropped).
            stopping.set()
            for process, _ in list(running.values()):
                process.terminate()
            threads.shutdown(wait=True, cancel_futures=True)

    def _one_task(self, context, task: BatchTask, running: dict, stopping: threading.Event) -> TaskResult:
        if stopping.is_set():
            return TaskResult(task, "interrupted")
        started = time.perf_counter()
        counts = context.Array("q", 2, lock=False)
        receiving, sending = context.Pipe(duplex=False)
        process = context.Process(target=_local_worker, args=(task, self.cores_each, counts, sending),
                                  name=f"stream-cari batch: {task.clip.name}")
        process.start()
        sending.close()
        running[task.index] = (process, counts)
        try:
            if stopping.is_set():  # stopped while this one started
                process.terminate()
            try:
                status, report, error = receiving.recv()
            except EOFError:  # it died without a word
                status, report, error = "failed", None, None
            process.join()
        finally:
            running.pop(task.index, None)
            receiving.close()
        if status == "failed" and error is None:
            error = _died(process.exitcode)
            _remove_leftovers(task)
        if status == "interrupted" and not stopping.is_set():
            status, error = "failed", "its worker was stopped by a signal (SIGINT or SIGTERM) before the clip ended"
        return TaskResult(task, status, report, error, time.perf_counter() - started)


def ray_module() -> ModuleType:
    """Ray, an optional extra; its absence is an :class:`InputError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError("--ray needs Ray, an optional extra: pip install 'stream-cari[ray]'") from None
    return ray


def check_ray_address(address: str) -> None:
    """Refuse, within seconds, an address where nothing answers (``ray.init`` would wait minutes).

    ``address`` is ``HOST:PORT`` (the head's GCS), ``ray://HOST:PORT`` (a Ray
    client server) or ``auto`` (the cluster this machine runs, as Ray finds it).

    Raises
    ------
    InputError
        Not such an address, or nothing accepts a connection there.
    """
    if address == "auto":
        return
    host, colon, port = address.removeprefix("ray://").rpartition(":")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"--ray {address}: expected HOST:PORT, ray://HOST:PORT or auto")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise InputError(f"--ray {address}: no Ray cluster answers there ({exc.strerror or exc})") from None


class ProgressBoard:
    """A Ray actor holding each running clip's frame counts, as its task sends them."""

    def __init__(self) -> None:
        self.counts: FrameCounts = {}

    def update(self, index: int, done: int, expected: int) -> None:
        self.counts[index] = (done, expected)

    def ended(self, index: int) -> None:
        self.counts.pop(index, None)

    def snapshot(self) -> FrameCounts:
        return dict(self.counts)


def _ray_task(task: BatchTask, board) -> tuple[str, dict | None, str | None, float]:
    """One task as a Ray task: its frame counts to the ``board`` actor every :data:`POLL_S` at most."""
    started = time.perf_counter()
    # The one CPU the task declared, by which its encoder and decoder size their threads.
    share_cores(1)
    last_sent = [0.0]

    def progress(done: int, expected: int, elapsed_s: float) -> None:
        now = time.monotonic()
        if now - last_sent[0] >= POLL_S:
            last_sent[0] = now
            board.update.remote(task.index, done, expected)

    outcome = _outcome(task, progress)
    board.ended.remote(task.index)
    return (*outcome, time.perf_counter() - started)


def _gpu_share(nodes: list[dict]) -> float:
    """The GPU share a clip's task declares: every CPU slot of the emptiest GPU node gets an equal share
    of its GPUs, so rendering can use them; 0 unless every node that has CPUs has a GPU too (a task
    declaring one could not run on the others)."""
    shares = []
    for node in nodes:
        resources = node.get("Resources", {})
        if node.get("Alive") and resources.get("CPU", 0) > 0:
            shares.append(resources.get("GPU", 0.0) / resources["CPU"])
    return min(shares) if shares and min(shares) > 0 else 0.0


class RayCluster:
    """Each clip a Ray task of one CPU (and a GPU share where every node has GPUs): a local cluster
    started for the batch, or an existing one joined at ``address``.

    The inputs and the output folder must be at the same paths on every node
    (one machine, or a shared file system). A task whose worker or node is
    lost fails its clip (never retried within the batch: a rerun redoes it).

    Parameters
    ----------
    address : str, optional
        An existing cluster (see :func:`check_ray_address`); None starts one
        here, of ``workers`` CPUs.
    workers : int, optional
        Clips at a time (default: the cluster's CPUs).
    """

    name = "ray"

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.address = address
        self._asked_workers = workers
        self.workers = workers or 0
        self.gpu_share = 0.0
        self._ray: ModuleType | None = None

    def __enter__(self) -> RayCluster:
        ray = ray_module()
        if self.address is not None:
            check_ray_address(self.address)
        where = self.address or "(a local cluster)"
        try:
            if self.address is None:
                ray.init(num_cpus=self._asked_workers or usable_cores(), include_dashboard=False,
                         log_to_driver=False, logging_level=logging.WARNING)
            else:
                ray.init(address=self.address, log_to_driver=False, logging_level=logging.WARNING)
        except Exception as exc:  # Ray raises ConnectionError, RuntimeError or ValueError, case by case
            message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(f"--ray {where}: cannot start or join a Ray cluster ({message})") from None
        self._ray = ray
        cpus = int(ray.cluster_resources().get("CPU", 0))
        self.workers = min(self._asked_workers, cpus) if self._asked_workers else cpus
        self.gpu_share = _gpu_share(ray.nodes())
        if self.workers < 1:
            ray.shutdown()
            raise InputError(f"--ray {where}: the cluster has no CPU to run a clip on")
        return self

    def __exit__(self, *exc_info) -> None:
        if self._ray is not None:
            self._ray.shutdown()
            self._ray = None

    def run(self, tasks: list[BatchTask], on_frames: Callable[[FrameCounts], None]) -> Iterator[TaskResult]:
        """Each task's result as it ends; at most :attr:`workers` are given to Ray at a time."""
        ray = self._ray
        if ray is None:
            raise RuntimeError("RayCluster.run needs the cluster entered first (with RayCluster(...) as engine)")
        board = ray.remote(ProgressBoard).options(num_cpus=0).remote()
        remote = ray.remote(_ray_task).options(num_cpus=1, num_gpus=self.gpu_share, max_retries=0)
        waiting = list(tasks)
        in_flight: dict = {}
        try:
            while waiting or in_flight:
                while waiting and len(in_flight) < self.workers:
                    task = waiting.pop(0)
                    in_flight[remote.remote(task, board)] = task
                ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=POLL_S)
                on_frames(ray.get(board.snapshot.remote()))
                for ref in ready:
                    yield self._result(ray, ref, in_flight.pop(ref))
        finally:
            # Interrupted, or the caller stopped reading: each running task gets a KeyboardInterrupt and
            # drops its outputs, as a local worker does.
            for ref in in_flight:
                ray.cancel(ref)
            if in_flight:
                ray.wait(list(in_flight), num_returns=len(in_flight), timeout=RAY_CANCEL_WAIT_S)
            for task in in_flight.values():
                _remove_leftovers(task)

    @staticmethod
    def _result(ray: ModuleType, ref, task: BatchTask) -> TaskResult:
        try:
            status, report, error, wall_s = ray.get(ref)
        except ray.exceptions.RayError as exc:  # its worker or node was lost, or it could not be run
            _remove_leftovers(task)
            text = str(exc).strip()
            reason = text.splitlines()[0] if text else ""
            return TaskResult(task, "failed", error=f"its Ray task was lost ({type(exc).__name__}: {reason})")
        if status == "interrupted":  # not cancelled by the batch, which yields nothing once it cancels
            status, error = "failed", "its Ray task was interrupted before the clip ended"
        return TaskResult(task, status, report, error, wall_s)
