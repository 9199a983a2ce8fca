"""Where the work runs: one interface for everything the command line fans out.

A caller (a compare's method groups and seeds, an experiment grid's rows, linear-check's
variants, the report's units) hands an `Executor` a list of `Task` s and reads back one
`Outcome` per task as each finishes, in whatever order they finish. Two implementations:

* `LocalExecutor` (the default, nothing to install): ``jobs == 1`` runs the tasks in the
  calling process one after another, in order; ``jobs > 1`` runs them in that many spawned
  worker processes (`worker_pool`), each with ``threads`` torch threads.
* `RayExecutor` (``--executor ray``, the ``ray`` extra: ``pip install "sedc-toolkit[ray]"``):
  every task is a Ray task asking for ``cpus_per_task`` CPUs and ``gpus_per_task`` GPUs and
  running ``threads`` torch threads, on a cluster started elsewhere (``address="auto"`` or
  ``"HOST:PORT"``) or on a local Ray instance that the executor starts and stops itself
  (``address=None``, capped at ``num_cpus``, by default the CPUs this process may use).

The numbers do not depend on the executor: a task is a plain function of its arguments (data,
tasks and seeds are made by the caller and shipped with it), and every method draws from its
own seeded generators, so a task gives the same result in the calling process, in a local
worker and on any Ray node (with one torch thread; CPU).

Faults. A task whose function raises gives an `Outcome` with ``error`` set (the exception's
type and message); the others go on. On Ray a task whose worker process dies (killed, out of
memory, its node lost) is run again up to ``max_retries`` times (Ray's own retries; an
exception raised by the function is not retried, it would raise again), then its `Outcome`
says that the worker died and how often it was tried. Locally a worker that dies breaks
Python's process pool: the tasks it had not finished get an `Outcome` with that reason (no
retries). Leaving the iteration early (Ctrl-C, an exception in the caller) cancels every task
not yet finished, on Ray as locally. On Linux a local worker also ends when its parent process
ends without a chance to stop it (``kill -9``): each asks the kernel for a parent-death signal
at its start (`_init_worker`). The pool must then be started, and `LocalExecutor.run`
iterated, from a thread that outlives it (the signal follows the starting thread).

Progress: with a ``progress`` sink `Executor.run` reports one line per finished task, with
how many of the run's tasks are running and how many wait (`RayExecutor`: the running count
is what the cluster's busy CPUs, or GPUs, can hold of them; the cluster may run other work).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import pickle
import socket
import sys
import time
import warnings
from abc import ABC, abstractmethod
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

#: What to install for `RayExecutor` (the package's optional extra).
RAY_INSTALL = 'pip install "sedc-toolkit[ray]"'
#: The packages whose code a `RayExecutor` ships to an existing cluster (``ship_code``).
PACKAGES = ("dynamics", "classical", "sedc", "comparisons")


@dataclass(frozen=True)
class Task:
    """One piece of work: ``fn(*args)``, with ``key`` (the caller's, returned in the
    `Outcome`) and a short ``label`` for progress lines. ``fn`` must be importable by name
    (a module-level function) so that a worker process can run it."""

    key: Any
    fn: Callable[..., Any]
    args: tuple[Any, ...]
    label: str
    group: str | None = None
    """Tasks of one group never run at the same time in a `LocalExecutor` (two that each need
    most of the machine's memory); None: no constraint. Ray places tasks by their resources
    and ignores it."""


@dataclass(frozen=True)
class Outcome:
    """A finished `Task`: its ``value`` (None when it failed), ``error`` (None, or a sentence
    saying why it failed), the ``node`` it ran on (`node_name`; for a task whose worker died,
    where the executor last saw it) and the ``seconds`` the function ran."""

    key: Any
    label: str
    value: Any
    error: str | None
    node: str
    seconds: float

    @property
    def ok(self) -> bool:
        """True when the task's function returned."""
        return self.error is None


#: Most torch threads `default_threads` picks (more hardly pay for networks of this size).
DEFAULT_THREAD_CAP = 4


def free_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one, else the count)."""
    try:
        return len(os.sched_getaffinity(0)) or 1
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def busy_cpus(window: float = 0.25) -> float | None:
    """CPUs other processes keep busy right now: (1 − idle share) × CPU count over ``window``
    seconds of the kernel's counters (``/proc/stat``: user, nice, system, irq, softirq and steal
    time against idle and iowait; this process sleeps meanwhile, so its own use is not counted).
    None where the counters are not there (not Linux)."""

    def sample() -> tuple[int, int] | None:
        try:
            with open("/proc/stat") as f:
                fields = [int(v) for v in f.readline().split()[1:]]
        except (OSError, ValueError):
            return None
        if len(fields) < 5:
            return None
        idle = fields[3] + fields[4]
        return sum(fields[:8]) - idle, sum(fields[:8])

    a = sample()
    if a is None:
        return None
    time.sleep(window)
    b = sample()
    if b is None or b[1] <= a[1]:
        return None
    return (b[0] - a[0]) / (b[1] - a[1]) * (os.cpu_count() or 1)


def default_threads(cap: int = DEFAULT_THREAD_CAP) -> int:
    """Torch threads of a process that runs one training or planning task at a time: the CPUs
    this process may use (`free_cpus`) less those other processes keep busy now (`busy_cpus`,
    rounded to the nearest whole CPU), at least 1 and at most ``cap``.

    Why: a torch thread that shares its core with another busy process makes every parallel
    region wait for it, and its siblings spin meanwhile, so a thread count above the idle CPUs
    can run slower than one thread (the README's thread table); on idle CPUs more threads help the larger
    networks (burgers). Where the load cannot be read the count is 1, the choice that never
    falls into that trap."""
    busy = busy_cpus()
    if busy is None:
        return 1
    return max(1, min(int(cap), free_cpus() - int(busy + 0.5)))


def node_name() -> str:
    """Where this process runs: the host name, followed on a Ray node by the first 8 hex
    digits of its node ID (``host (ray node 1a2b3c4d)``: several nodes may share a host)."""
    host = socket.gethostname()
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        return f"{host} (ray node {ray.get_runtime_context().get_node_id()[:8]})"
    return host


def machine_name() -> str:
    """What this process computes on, as far as it can change a trained number: the CPU's
    model (``/proc/cpuinfo``'s first ``model name``, else `platform.processor` or
    `platform.machine`), the vector instructions PyTorch's kernels use
    (`torch.backends.cpu.get_cpu_capability`, e.g. ``AVX2``) and PyTorch's version, e.g.
    ``AMD EPYC, AVX2, torch 2.13.0+cpu``. PyTorch and MKL pick their kernels by CPU, so a
    training run on another CPU model can end at other weights from the same seeds."""
    import platform

    import torch

    cpuinfo = Path("/proc/cpuinfo")  # Linux only; elsewhere the platform module's names
    lines = cpuinfo.read_text().splitlines() if cpuinfo.is_file() else []
    model = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "")
    model = model or platform.processor() or platform.machine() or "unknown CPU"
    return f"{model}, {torch.backends.cpu.get_cpu_capability()}, torch {torch.__version__}"


def set_threads(threads: int) -> None:
    """``threads`` torch threads and as many BLAS threads (NumPy's and SciPy's OpenBLAS or MKL,
    through `threadpoolctl`) in this process. The BLAS pool falls into the trap of
    `default_threads` too: left at its default of one thread per CPU, a NumPy matrix product
    above OpenBLAS's threading threshold (swing39's simulator at batch 8000, a least-squares
    fit on every transition) waits for a thread that shares its core with a busy process."""
    import torch
    from threadpoolctl import threadpool_limits

    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads must be a positive int; got {threads!r}")
    torch.set_num_threads(threads)
    threadpool_limits(threads, user_api="blas")  # applies now and stays: only a `with` block would restore it


#: Linux ``prctl`` option: the signal a process gets when the thread that started it ends.
PR_SET_PDEATHSIG = 1


def _init_worker(threads: int, parent: int) -> None:
    """A pool worker's start: ``threads`` torch and BLAS threads (`set_threads`), and on Linux
    the worker ends with its parent. ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` asks the kernel for SIGTERM when the parent
    ends, however it ends (``kill -9`` included, where no handler of the parent runs to stop
    its workers); a parent already gone before that call (the worker's parent pid is no longer
    ``parent``) ends the worker at once; a failed call warns. Elsewhere only the threads are set."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        if ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            warnings.warn(f"prctl(PR_SET_PDEATHSIG) failed ({os.strerror(ctypes.get_errno())}): this worker "
                          "outlives a parent killed with SIGKILL", RuntimeWarning, stacklevel=1)
        if os.getppid() != parent:
            os._exit(1)
    set_threads(threads)


def _timed_call(fn: Callable[..., Any], args: tuple[Any, ...], threads: int | None) -> tuple[Any, str | None, str, float]:
    """``(value, error, node, seconds)`` of ``fn(*args)`` in this process; an exception becomes
    ``error`` (its type and message). ``threads``: torch and BLAS threads to set first (None: leave)."""
    if threads is not None:
        set_threads(threads)
    start = time.perf_counter()
    try:
        value, error = fn(*args), None
    except Exception as exc:  # noqa: BLE001 - the task's failure is its outcome
        value, error = None, describe_exception(exc)
    return value, error, node_name(), time.perf_counter() - start


def worker_pool(jobs: int, threads: int) -> ProcessPoolExecutor:
    """``jobs`` spawned worker processes with ``threads`` torch threads each (spawn, not fork:
    a forked torch process can deadlock on the parent's thread pool); on Linux each ends when
    this process ends (`_init_worker`)."""
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                               initializer=_init_worker, initargs=(threads, os.getpid()))


def _positive_int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{what} must be a positive int; got {value!r}")
    return value


class Executor(ABC):
    """Runs `Task` s and yields their `Outcome` s as they finish (see the module docstring).

    Use it as a context manager, or call `close` when done; `start` (also called by the first
    `run`) connects to whatever it runs on, so that a bad address is found before any work."""

    #: Short name in progress lines and on the command line.
    name: str = ""
    #: True when tasks run in the calling process, one after another (the callers then keep
    #: their own in-process loop, which also runs methods registered at run time).
    inline: bool = False
    #: True when a task's files would land on another machine's disk: the callers then return
    #: what a task wrote instead of leaving it where it ran (`report`'s units).
    remote: bool = False
    #: Torch threads of each task.
    threads: int = 1

    def start(self) -> "Executor":
        """Connect (nothing to do for a local executor); returns ``self``."""
        return self

    def close(self) -> None:
        """Release what `start` took (nothing for a local executor)."""

    def __enter__(self) -> "Executor":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def local_budget(self, budget: dict[str, Any] | None) -> dict[str, Any] | None:
        """The diffusion budget as this process may build models with it, to check settings and
        group methods before the tasks run (identical here; `RayExecutor` checks a GPU device
        against the cluster instead of this machine)."""
        return budget

    @abstractmethod
    def run(self, tasks: Sequence[Task], progress: Callable[[str], None] | None = None) -> Iterator[Outcome]:
        """Run ``tasks``; yield one `Outcome` per task as it finishes. Closing the iterator
        before the end (``contextlib.closing``, an exception in the loop) cancels the rest."""

    def _report(self, progress: Callable[[str], None] | None, o: Outcome, done: int, total: int, running: int) -> None:
        if progress is None:
            return
        what = "finished" if o.ok else f"FAILED ({o.error})"
        progress(f"[{self.name}] {done}/{total} {what}: {o.label} on {o.node}, {o.seconds:.1f} s; "
                 f"{running} running, {total - done - running} pending")


class LocalExecutor(Executor):
    """This machine: ``jobs == 1`` in the calling process (inline, in the tasks' order; torch's
    thread count is left as it is), ``jobs > 1`` in that many spawned worker processes of
    ``threads`` torch threads each (at most one per task). A free worker takes the first
    pending task whose `Task.group` has no task running."""

    name = "local"

    def __init__(self, jobs: int = 1, threads: int = 1) -> None:
        self.jobs = _positive_int(jobs, "jobs")
        self.threads = _positive_int(threads, "threads")
        self.inline = self.jobs == 1

    def run(self, tasks: Sequence[Task], progress: Callable[[str], None] | None = None) -> Iterator[Outcome]:
        """Run ``tasks`` (inline, or on the worker pool as the class docstring says) and yield each
        `Outcome` as it finishes; ``progress`` receives one line per finished task."""
        tasks = list(tasks)
        if not tasks:
            return
        if self.inline:
            for done, t in enumerate(tasks, 1):
                o = Outcome(t.key, t.label, *_timed_call(t.fn, t.args, None))
                self._report(progress, o, done, len(tasks), 0)
                yield o
            return
        workers = min(self.jobs, len(tasks))
        pool = worker_pool(workers, self.threads)
        pending, running, done, broken = list(tasks), {}, 0, None

        def launch() -> None:  # fill free workers, in the tasks' order, skipping a busy group
            nonlocal broken
            while pending and len(running) < workers and broken is None:
                busy = {t.group for t in running.values() if t.group is not None}
                i = next((i for i, t in enumerate(pending) if t.group is None or t.group not in busy), None)
                if i is None:
                    return
                try:
                    running[pool.submit(_timed_call, pending[i].fn, pending[i].args, None)] = pending[i]
                except BrokenProcessPool as exc:
                    broken = _died(exc)
                    return
                pending.pop(i)

        try:
            launch()
            while running or pending:
                if not running:  # the pool broke: what is left cannot start
                    t = pending.pop(0)
                    o = Outcome(t.key, t.label, None, broken, node_name(), 0.0)
                else:
                    finished, _ = wait(set(running), return_when=FIRST_COMPLETED)
                    fut = next(iter(finished))
                    t = running.pop(fut)
                    try:
                        o = Outcome(t.key, t.label, *fut.result())
                    except BrokenProcessPool as exc:  # a worker died (memory, signal): its pool is gone
                        broken = _died(exc)
                        o = Outcome(t.key, t.label, None, broken, node_name(), 0.0)
                    except Exception as exc:  # noqa: BLE001 - e.g. arguments that do not pickle
                        o = Outcome(t.key, t.label, None, f"{type(exc).__name__}: {exc}", node_name(), 0.0)
                done += 1
                launch()
                self._report(progress, o, done, len(tasks), len(running))
                yield o
        finally:
            if running or pending:  # stopped early: drop the queue and stop the workers at once
                procs = list(getattr(pool, "_processes", {}).values())
                pool.shutdown(wait=False, cancel_futures=True)
                for proc in procs:
                    proc.terminate()
            else:
                pool.shutdown()


def _died(exc: BaseException) -> str:
    """The error of a task whose local worker process died (or whose pool a dead worker broke)."""
    return f"worker process died: {type(exc).__name__}: {exc}"


def _ray_task(threads: int, fn_blob: bytes, *arg_blobs: bytes) -> tuple[Any, str | None, str, float]:
    """A `RayExecutor` task: unpickle the function and its arguments (each shipped once per run
    through the object store; unpickled here they are ordinary writable arrays, as in a local
    worker) and call it (`_timed_call`)."""
    from ray import cloudpickle

    return _timed_call(cloudpickle.loads(fn_blob), tuple(cloudpickle.loads(b) for b in arg_blobs), threads)


class RayExecutor(Executor):
    """Ray: each task a Ray task of ``cpus_per_task`` CPUs, ``gpus_per_task`` GPUs and
    ``threads`` torch threads (default: ``cpus_per_task`` rounded down, at least 1).

    ``address``: ``"auto"`` (the cluster started on this machine with ``ray start``),
    ``"HOST:PORT"`` (its head), or None to start a local Ray instance of ``num_cpus`` CPUs (by
    default the CPUs this process may use, `free_cpus`) and stop it on `close`. A worker that
    dies is retried ``max_retries`` times. ``ship_code`` (default: when ``address`` is given)
    sends this process's copy of the toolkit's packages (`PACKAGES`) to the cluster through
    Ray's ``runtime_env`` ``py_modules``, so every node runs the code the driver runs (the
    report's code version); without it the nodes must have the same version installed.
    ``runtime_env`` adds to it (e.g. ``{"env_vars": {"PYTHONPATH": ...}}`` for a system or
    method module of your own). Ray forwards the workers' output to this process, each redraw
    of a progress bar as a line: the bars redraw of their own accord once a minute
    (``TQDM_MININTERVAL=60`` unless ``runtime_env`` sets it), besides the refreshes a method
    asks for itself (SEDC's training: every 50 steps). Without Ray installed the constructor raises ValueError naming the extra to
    install."""

    name = "ray"
    remote = True

    def __init__(self, address: str | None = None, cpus_per_task: float = 1.0, gpus_per_task: float = 0.0,
                 threads: int | None = None, max_retries: int = 2, num_cpus: int | None = None,
                 runtime_env: dict[str, Any] | None = None, ship_code: bool | None = None) -> None:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError(f"--executor ray needs Ray, which is not installed; install the toolkit's ray extra: "
                             f"{RAY_INSTALL} (or pip install ray)") from None
        for what, value in (("cpus_per_task", cpus_per_task), ("gpus_per_task", gpus_per_task)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0 or value == float("inf"):
                raise ValueError(f"{what} must be a finite number >= 0; got {value!r}")
        if cpus_per_task == 0 and gpus_per_task == 0:
            raise ValueError("cpus_per_task and gpus_per_task are both 0; a task must ask for some CPU or GPU")
        if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
            raise ValueError(f"max_retries must be an int >= 0; got {max_retries!r}")
        if address is not None and (not isinstance(address, str) or not address):
            raise ValueError(f"address must be 'auto' or HOST:PORT of a Ray head; got {address!r}")
        if num_cpus is not None:
            if address is not None:
                raise ValueError("num_cpus sizes a local Ray instance; with an address the cluster's own CPUs count")
            _positive_int(num_cpus, "num_cpus")
        self.address, self.cpus_per_task, self.gpus_per_task = address, float(cpus_per_task), float(gpus_per_task)
        self.threads = _positive_int(threads, "threads") if threads is not None else max(1, int(cpus_per_task))
        self.max_retries, self.num_cpus = max_retries, num_cpus
        self.ship_code = address is not None if ship_code is None else bool(ship_code)
        self.runtime_env = dict(runtime_env or {})
        self._owner = False
        self._started = False
        self._remote: Any = None

    def describe(self) -> str:
        """Where the tasks run and what each asks for, in words."""
        where = f"the Ray cluster at {self.address}" if self.address else f"a local Ray instance of {self.num_cpus or free_cpus()} CPUs"
        return (f"{where}; per task {self.cpus_per_task:g} CPU, {self.gpus_per_task:g} GPU, {self.threads} torch "
                f"thread(s), up to {self.max_retries} retries")

    def local_budget(self, budget: dict[str, Any] | None) -> dict[str, Any] | None:
        """``budget`` with a CUDA ``device`` replaced by ``cpu``: the driver need not have a GPU
        (the cluster's GPUs are checked by `start`); every other field is checked as given."""
        if budget and str(budget.get("device", "cpu")).startswith("cuda"):
            return {**budget, "device": "cpu"}
        return budget

    def _runtime_env(self) -> dict[str, Any]:
        env = dict(self.runtime_env)
        # Ray forwards every redraw of a worker's progress bar as a line: one a minute is plenty
        env["env_vars"] = {"TQDM_MININTERVAL": "60", **env.get("env_vars", {})}
        if self.ship_code:
            import importlib

            mods = [str(Path(importlib.import_module(p).__file__).parent) for p in PACKAGES]
            env["py_modules"] = mods + list(env.get("py_modules", []))
            env["excludes"] = list(env.get("excludes", [])) + ["__pycache__", "*.pyc"]
        return env

    def start(self) -> "RayExecutor":
        """Connect to the cluster (or start the local instance) unless Ray is already
        initialised in this process; check that some node has the CPUs and GPUs a task asks
        for (ValueError otherwise: such a task would wait for ever)."""
        if self._started:
            return self
        import logging

        import ray

        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING, "runtime_env": self._runtime_env()}
            if self.address is None:
                kw["num_cpus"] = self.num_cpus or free_cpus()
            try:  # address "local": a new instance, even where `ray start` left a cluster running
                ray.init(address=self.address or "local", **kw)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise ValueError(f"cannot reach a Ray cluster at address {self.address!r} ({exc}); start one with "
                                 "`ray start --head`, or leave out --address to start a local instance") from None
            self._owner = True
        self._started = True
        nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
        for what, need in (("CPU", self.cpus_per_task), ("GPU", self.gpus_per_task)):
            most = max((r.get(what, 0.0) for r in nodes), default=0.0)
            if need > most:
                self.close()
                raise ValueError(f"a task asks for {need:g} {what}(s) but no node of the Ray cluster has more than {most:g}; "
                                 f"lower --{what.lower()}s-per-task or add such a node")
        self._remote = ray.remote(_ray_task)
        return self

    def close(self) -> None:
        """Disconnect (and stop the local instance) if `start` connected."""
        if self._owner:
            import ray

            ray.shutdown()
        self._owner = self._started = False

    def _running(self, outstanding: int) -> int:
        """How many of ``outstanding`` tasks the cluster's busy resources can hold now."""
        import ray

        total, free = ray.cluster_resources(), ray.available_resources()
        slots = []
        for what, need in (("CPU", self.cpus_per_task), ("GPU", self.gpus_per_task)):
            if need > 0:
                slots.append(int((total.get(what, 0.0) - free.get(what, 0.0)) / need + 1e-9))
        return max(0, min([outstanding, *slots]))

    def run(self, tasks: Sequence[Task], progress: Callable[[str], None] | None = None) -> Iterator[Outcome]:
        """Submit ``tasks`` as Ray tasks (each distinct argument put once into the object store; the
        cluster's CPUs and ``cpus_per_task`` decide how many run at once) and yield each `Outcome`
        as it finishes; a task whose worker dies is retried up to ``max_retries`` times, then
        reported failed. Leaving the iteration early cancels what has not finished."""
        tasks = list(tasks)
        if not tasks:
            return
        import ray
        from ray import cloudpickle

        self.start()
        shipped: dict[int, Any] = {}  # id of an argument -> its object-store reference (one per run)

        def put(obj: Any) -> Any:
            if id(obj) not in shipped:
                shipped[id(obj)] = ray.put(cloudpickle.dumps(obj))
            return shipped[id(obj)]

        refs = {}
        for t in tasks:
            opts = dict(num_cpus=self.cpus_per_task, num_gpus=self.gpus_per_task, max_retries=self.max_retries,
                        retry_exceptions=False, name=t.label[:100])
            refs[self._remote.options(**opts).remote(self.threads, put(t.fn), *(put(a) for a in t.args))] = t
        left, done = list(refs), 0
        try:
            while left:
                ready, left = ray.wait(left, num_returns=1, timeout=0.5)  # back in Python twice a second: Ctrl-C works
                if not ready:
                    continue
                t = refs[ready[0]]
                try:
                    o = Outcome(t.key, t.label, *ray.get(ready[0]))
                except ray.exceptions.RayError as exc:  # the worker died on every try, or its node was lost
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
                    o = Outcome(t.key, t.label, None, f"worker died (tried {1 + self.max_retries} times): "
                                f"{type(exc).__name__}: {first}", node_name(), 0.0)
                done += 1
                self._report(progress, o, done, len(tasks), self._running(len(left)))
                yield o
        finally:
            for ref in left:  # stopped early: cancel what has not finished
                ray.cancel(ref, force=True)


def make_executor(kind: str = "local", *, jobs: int = 1, threads: int = 1, address: str | None = None,
                  cpus_per_task: float | None = None, gpus_per_task: float | None = None,
                  thread_count_given: bool = True, **ray_options: Any) -> Executor:
    """The executor ``kind`` (``"local"`` or ``"ray"``) from command-line style settings.

    ``local``: `LocalExecutor` (``jobs``, ``threads``); ``address``, ``cpus_per_task`` and
    ``gpus_per_task`` are Ray's and refused here. ``ray``: `RayExecutor`; ``jobs > 1`` is
    refused (the cluster's CPUs and ``cpus_per_task`` decide how many tasks run at once), and
    ``threads`` counts only when ``thread_count_given`` (else each task runs
    ``cpus_per_task`` threads). Raises ValueError naming what was expected and what came."""
    if kind == "local":
        given = [n for n, v in (("--address", address), ("--cpus-per-task", cpus_per_task), ("--gpus-per-task", gpus_per_task)) if v is not None]
        if given:
            raise ValueError(f"{', '.join(given)} {'applies' if len(given) == 1 else 'apply'} only to --executor ray; the "
                             "local executor runs --jobs processes of --threads torch threads")
        return LocalExecutor(jobs, threads)
    if kind == "ray":
        if jobs != 1:
            raise ValueError(f"--jobs {jobs} sizes the local process pool; with --executor ray the cluster's CPUs and "
                             "--cpus-per-task decide how many tasks run at once")
        return RayExecutor(address, 1.0 if cpus_per_task is None else cpus_per_task, gpus_per_task or 0.0,
                           threads if thread_count_given else None, **ray_options)
    raise ValueError(f"unknown executor {kind!r}; expected 'local' or 'ray'")


def picklable(obj: Any) -> bool:
    """True when ``obj`` pickles (by reference, for a function: it can reach a worker that can
    import its module)."""
    try:
        pickle.dumps(obj)
    except Exception:  # noqa: BLE001 - lambdas, local functions, open handles ...
        return False
    return True


def describe_exception(exc: BaseException) -> str:
    """``Type: message (at file.py:line)``: an exception as a status sentence, with the place
    it was raised."""
    import traceback

    where = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    at = f" (at {Path(where.filename).name}:{where.lineno})" if where else ""
    return f"{type(exc).__name__}: {exc}{at}"


@contextlib.contextmanager
def chosen(executor: Executor | None, jobs: int = 1, threads: int = 1) -> Iterator[Executor]:
    """``executor`` as given (left open: its owner closes it), or a `LocalExecutor` of ``jobs``
    processes with ``threads`` torch threads (closed on exit). ``jobs > 1`` beside an
    ``executor`` is refused: the executor decides how many tasks run at once."""
    if executor is None:
        with LocalExecutor(jobs, threads) as ex:
            yield ex
        return
    _positive_int(jobs, "jobs")
    _positive_int(threads, "threads")
    if jobs != 1:
        raise ValueError(f"jobs={jobs} beside an executor: the executor ({executor.name}) decides how many tasks run at once")
    yield executor
