"""Executors: the local one inline and in worker processes, Ray on a two-node cluster on this
machine (same numbers as the local executor, retries, failed statuses, resume, cancellation),
and the toolkit without Ray."""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import closing
from pathlib import Path

import numpy as np
import pytest

from comparisons import cli, executors, harness
from comparisons import methods as registry
from comparisons import report as rep
from comparisons.executors import LocalExecutor, Task

#: A module the tests write to a temporary folder and put on the workers' PYTHONPATH: a
#: method whose ``fit`` kills its own worker process while the file ``die`` lies beside it,
#: and a slow task for cancellation.
PLUGIN = '''
import os
import time
from pathlib import Path

import numpy as np

import dynamics

HERE = Path(__file__).parent


class Flaky:
    """Zero control; while HERE/die exists, fit notes an attempt and kills its process."""

    def __init__(self, system):
        self.system = system

    def fit(self, data):
        if (HERE / "die").exists():
            with open(HERE / "attempts", "a") as f:
                f.write(f"{os.getpid()}\\n")
            os._exit(3)
        return self

    def plan(self, y0, yf):
        return dynamics.Plan(np.zeros((len(y0), self.system.horizon, self.system.control_dim)))


def make(system, preset, seed):
    return Flaky(system)


def held_unit(name, *args):
    """comparisons.report's task for the report unit ``name``, held at its start until
    HERE/release-<name> exists (at most 300 s); HERE/held-<name>-<pid> says that this worker
    process waits, so that a test can kill it there, not race the unit to its end."""
    (HERE / f"held-{name}-{os.getpid()}").write_text("")
    deadline = time.time() + 300
    while not (HERE / f"release-{name}").exists() and time.time() < deadline:
        time.sleep(0.05)
    from comparisons import report

    return report._run_unit_shipped(name, *args)


def touch_later(path, seconds):
    Path(path + ".started").write_text("started")
    time.sleep(seconds)
    Path(path).write_text("ran to the end")
    return seconds


def touch_once_started(path, other, seconds):
    # like touch_later, but holds until the task writing `other` has started (at most 120 s),
    # so that "runs beside it" does not hang on how fast a worker process starts
    Path(path + ".started").write_text("started")
    deadline = time.time() + 120
    while not Path(other + ".started").exists() and time.time() < deadline:
        time.sleep(0.01)
    time.sleep(seconds)
    Path(path).write_text("ran to the end")
    return seconds
'''


@pytest.fixture()
def plugin(tmp_path, monkeypatch):
    """The `PLUGIN` module, importable here (and in spawned workers, which inherit sys.path)."""
    folder = tmp_path / "plugin"
    folder.mkdir()
    (folder / "sedc_test_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(folder))
    sys.modules.pop("sedc_test_plugin", None)
    import sedc_test_plugin

    yield sedc_test_plugin
    sys.modules.pop("sedc_test_plugin", None)
    registry.unregister("flaky")


def _wait_for(path: Path, seconds: float = 60.0) -> None:
    """Wait until ``path`` exists (a task has started), at most ``seconds``."""
    deadline = time.time() + seconds
    while not path.exists():
        assert time.time() < deadline, f"{path} did not appear"
        time.sleep(0.05)


def _without_timings(obj):
    """``obj`` without the keys that hold measured seconds (the only numbers that may differ)."""
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k not in ("train_seconds", "plan_seconds", "seconds")}
    return [_without_timings(v) for v in obj] if isinstance(obj, list) else obj


# ----------------------------------------------------------------------------- local
def test_local_executor_inline_and_in_workers() -> None:
    """One outcome per task, in any order, with its value or its failure, the host it ran on
    and one progress line per task; the same outcomes inline (in order) and in two workers."""
    tasks = [Task(x, math.sqrt, (x,), f"sqrt {x}") for x in (4.0, -1.0, 9.0)]
    for jobs in (1, 2):
        lines: list[str] = []
        outcomes = {o.key: o for o in LocalExecutor(jobs).run(tasks, lines.append)}
        assert outcomes[4.0].value == 2.0 and outcomes[9.0].value == 3.0 and outcomes[4.0].ok
        assert not outcomes[-1.0].ok and outcomes[-1.0].value is None
        assert outcomes[-1.0].error.startswith("ValueError: math domain error")
        assert {o.node for o in outcomes.values()} == {socket.gethostname()}
        assert len(lines) == 3 and lines[-1].startswith("[local] 3/3 ") and lines[-1].endswith("0 running, 0 pending")
        assert sum("FAILED (ValueError" in line for line in lines) == 1
    assert [o.key for o in LocalExecutor(1).run(tasks)] == [4.0, -1.0, 9.0]
    with pytest.raises(ValueError, match="jobs must be a positive int; got 0"):
        LocalExecutor(0)


def test_local_worker_that_dies_fails_its_tasks_and_stopping_early_cancels(plugin, tmp_path) -> None:
    """A worker process that dies breaks the pool: the tasks it had are failed outcomes that
    say so (no crash). Closing the iteration early stops the workers: a slow task never ends."""
    outcomes = list(LocalExecutor(2).run([Task("dies", os._exit, (3,), "exit"), Task("ok", math.sqrt, (4.0,), "sqrt")]))
    dead = {o.key: o for o in outcomes}["dies"]
    assert not dead.ok and dead.error.startswith("worker process died: BrokenProcessPool")
    mark = tmp_path / "slow-ran"
    tasks = [Task("quick", math.sqrt, (1.0,), "quick"), Task("slow", plugin.touch_later, (str(mark), 3.0), "slow")]
    with closing(LocalExecutor(2).run(tasks)) as it:
        assert next(it).key == "quick"
        _wait_for(Path(f"{mark}.started"))
    time.sleep(4.0)
    assert not mark.exists()


def test_the_toolkit_runs_without_ray(tmp_path) -> None:
    """With Ray not importable: the packages import without it, ``compare --jobs 2`` runs,
    and ``--executor ray`` is a usage error (exit 2) that names the extra to install."""
    script = f"""
import sys
sys.modules["ray"] = None  # as if Ray were not installed: import ray raises ImportError
from comparisons import cli, report, experiments, executors
assert "ray" not in [m for m in sys.modules if sys.modules[m] is not None]
args = ["compare", "--system", "oscillator", "--methods", "pid,min-energy", "--preset", "smoke", "--tasks", "2", "--quiet"]
assert cli.main(args + ["--jobs", "2", "--out", {str(tmp_path / "local")!r}]) == 0
sys.exit(cli.main(args + ["--executor", "ray", "--out", {str(tmp_path / "ray")!r}]))
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"})
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert 'error: --executor ray needs Ray, which is not installed; install the toolkit\'s ray extra: pip install "sedc-toolkit[ray]"' in proc.stderr
    assert json.loads((tmp_path / "local" / "results.json").read_text())["methods"]["min-energy"]["status"] == "ok"
    assert not (tmp_path / "ray").exists()


def test_ray_options_are_checked(monkeypatch, tmp_path, capsys) -> None:
    """Bad executor settings are ValueErrors naming what was expected; on the command line,
    usage errors (exit 2) before any work, in every subcommand."""
    with monkeypatch.context() as m:  # as if Ray were not installed; the module comes back after the block
        m.setitem(sys.modules, "ray", None)
        with pytest.raises(ValueError, match=r'pip install "sedc-toolkit\[ray\]"'):
            executors.RayExecutor()
    pytest.importorskip("ray")
    with pytest.raises(ValueError, match="cpus_per_task must be a finite number >= 0; got -1"):
        executors.RayExecutor(cpus_per_task=-1)
    with pytest.raises(ValueError, match="num_cpus sizes a local Ray instance"):
        executors.RayExecutor(address="auto", num_cpus=2)
    with pytest.raises(ValueError, match="unknown executor 'dask'; expected 'local' or 'ray'"):
        executors.make_executor("dask")
    assert executors.RayExecutor(cpus_per_task=2).threads == 2 and executors.RayExecutor(threads=3).threads == 3
    cases = [(["report", "--executor", "ray", "--units-at-once", "2"], "--units-at-once 2 sizes the local process pool"),
             (["sweep", "--cpus-per-task", "2"], "--cpus-per-task applies only to --executor ray"),
             (["linear-check", "--executor", "ray", "--jobs", "2"], "--jobs 2 sizes the local process pool")]
    for args, message in cases:
        assert cli.main(args + ["--preset", "smoke", "--out", str(tmp_path / "x"), "--quiet"]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------- Ray
@pytest.fixture(scope="module")
def cluster():
    """A Ray cluster of two nodes with one CPU each, on this machine (loopback, see conftest)."""
    pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    yield c
    c.shutdown()


def _on_ray(cluster, **kw) -> executors.RayExecutor:
    """An executor on ``cluster``: this checkout's packages shipped to it (as to any existing
    cluster), at most ``max_retries`` retries (1 unless given)."""
    return executors.RayExecutor(address=cluster.address, max_retries=kw.pop("max_retries", 1), **kw)


def _nodes(text: str) -> set[str]:
    return set(re.findall(r"\(ray node ([0-9a-f]{8})\)", text))


def _same_scores(a: Path, b: Path, methods: list[str]) -> None:
    """results.json scores and every array of controls/<method>.npz equal, bit for bit."""
    sa, sb = (json.loads((x / "results.json").read_text())["methods"] for x in (a, b))
    assert list(sa) == list(sb) == methods
    for m in methods:
        for key in ("target_loss", "target_loss_se", "energy", "energy_se", "status"):
            assert sa[m][key] == sb[m][key], (m, key)
        with np.load(a / "controls" / f"{m}.npz") as fa, np.load(b / "controls" / f"{m}.npz") as fb:
            assert sorted(fa.files) == sorted(fb.files) and {"u", "y", "target_loss", "energy"} <= set(fa.files)
            for key in fa.files:
                assert np.array_equal(fa[key], fb[key]), (m, key)


def test_compare_on_two_ray_nodes_equals_local(cluster, tmp_path, capsys) -> None:
    """``compare --executor ray --address ...`` on the two-node cluster: results.json scores and
    the saved controls equal the local executor's exactly; the tasks ran on both nodes; one
    progress line per finished task with the running and pending counts; ``sedc-cl`` shares
    ``sedc``'s training on Ray too."""
    methods = ["sedc", "sedc-cl", "pid", "min-energy"]
    args = ["compare", "--system", "rank_deficient", "--methods", ",".join(methods), "--preset", "smoke", "--tasks", "3",
            "--train-size", "40"]
    assert cli.main(args + ["--quiet", "--out", str(tmp_path / "local")]) == 0
    capsys.readouterr()
    assert cli.main(args + ["--executor", "ray", "--address", cluster.address, "--out", str(tmp_path / "ray")]) == 0
    err = capsys.readouterr().err
    _same_scores(tmp_path / "local", tmp_path / "ray", methods)
    lines = [line for line in err.splitlines() if line.startswith("[ray] ")]
    assert len(lines) == 3 and all(re.search(r"\d+ running, \d+ pending$", line) for line in lines), err[-3000:]
    assert lines[-1].startswith("[ray] 3/3 finished") and lines[-1].endswith("0 running, 0 pending")
    assert len(_nodes(err)) == 2, err[-3000:]
    summary = json.loads((tmp_path / "ray" / "results.json").read_text())
    assert summary["methods"]["sedc-cl"]["shared_training"] == "sedc"


def test_report_on_two_ray_nodes_equals_local_and_names_the_nodes(cluster, tmp_path) -> None:
    """A two-unit smoke report on the cluster: every score and saved control equals the local
    run's; each unit's record, timings.json and the page's timings table name its node."""
    units = ["rank-deficient", "linear-check"]
    common = ["report", "--preset", "smoke", "--tasks", "2", "--sections", ",".join(units), "--quiet"]
    assert cli.main(common + ["--out", str(tmp_path / "local")]) == 0
    assert cli.main(common + ["--executor", "ray", "--address", cluster.address, "--out", str(tmp_path / "ray")]) == 0
    _same_scores(tmp_path / "local" / "rank-deficient", tmp_path / "ray" / "rank-deficient", ["sedc", "sedc-no-dsd", "min-energy"])
    local, ray = (json.loads((tmp_path / x / "linear-check" / "results.json").read_text()) for x in ("local", "ray"))
    assert local["variants"] == ray["variants"]
    for u in units:
        a, b = (json.loads((tmp_path / x / "units" / f"{u}.json").read_text()) for x in ("local", "ray"))
        assert _without_timings(a["data"]) == _without_timings(b["data"])
        assert a["node"] == socket.gethostname() and _nodes(b["node"])
    timings = json.loads((tmp_path / "ray" / "timings.json").read_text())
    page = (tmp_path / "ray" / "README.md").read_text()
    assert "| unit | tasks | budget | minutes | finished | node |" in page
    assert all(f"| {timings['nodes'][u]} |" in page for u in units)


def test_a_dead_worker_is_retried_then_a_failed_status_and_resume_reruns_it(cluster, plugin, tmp_path) -> None:
    """A method whose worker dies in fit on every try: Ray runs it 1 + max_retries times, then
    its status says the task did not finish and why; the other methods are scored. With the
    fault gone, ``resume`` runs exactly that method and keeps the others."""
    import dynamics

    registry.register("flaky", plugin.make)  # importable: it travels to the workers with its task
    (plugin.HERE / "die").write_text("")
    system = dynamics.make("rank_deficient")
    y0, yf = system.tasks(2, seed=0)
    names = ["flaky", "pid", "min-energy"]
    env = {"env_vars": {"PYTHONPATH": str(plugin.HERE)}}
    with _on_ray(cluster, runtime_env=env) as ex:
        first = harness.compare(system, names, 20, y0, yf, preset="smoke", out=tmp_path / "run", progress=None, executor=ex,
                                plots=False)
    status = json.loads((tmp_path / "run" / "results.json").read_text())["methods"]
    assert status["flaky"]["status"].startswith("failed: task did not finish: worker died (tried 2 times): WorkerCrashedError")
    assert len((plugin.HERE / "attempts").read_text().split()) == 2
    assert status["pid"]["status"] == status["min-energy"]["status"] == "ok"
    (plugin.HERE / "die").unlink()
    lines: list[str] = []
    with _on_ray(cluster, runtime_env=env) as ex:
        again = harness.compare(system, names, 20, y0, yf, preset="smoke", out=tmp_path / "run", progress=lines.append,
                                executor=ex, plots=False, resume=True)
    assert [line for line in lines if "kept from the earlier run" in line] == [
        f"[rank_deficient seed 0] {m}: kept from the earlier run in {tmp_path / 'run'} (resume), ok" for m in ("pid", "min-energy")]
    assert again.summary["methods"]["flaky"]["status"] == "ok"
    assert again.summary["methods"]["pid"] == first.summary["methods"]["pid"]


def _kill_held(here: Path, unit: str, stop: threading.Event, killed: list[int], times: int) -> None:
    """Kill (SIGKILL) each worker process that holds the report unit ``unit`` at its start
    (`held_unit`'s marker ``held-<unit>-<pid>`` in ``here``), ``times`` times, then release the
    unit (``release-<unit>``: its next try runs through); also released on ``stop``."""
    while not stop.is_set() and len(killed) < times:
        for marker in sorted(here.glob(f"held-{unit}-*")):
            pid = int(marker.name.rsplit("-", 1)[1])
            if pid not in killed and len(killed) < times:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:  # a held worker leaves only at its 300 s deadline; gone is as good as killed
                    pass
                killed.append(pid)
        time.sleep(0.05)
    (here / f"release-{unit}").write_text("")


def test_report_unit_whose_worker_is_killed_is_retried_or_failed_and_resume_runs_it(cluster, plugin, tmp_path,
                                                                                    monkeypatch) -> None:
    """Two report units on Ray with one retry: linear-check's worker is killed once (its retry
    finishes the unit), rank-deficient's on both tries (the unit fails: the page holds the
    other and names it, `ReportIncomplete` says so). ``resume`` then runs exactly that unit.
    Each try waits at its start (`held_unit`) until its kill, so no load can let a try finish
    first."""
    units = ("rank-deficient", "linear-check")
    monkeypatch.setattr(rep, "_run_unit_shipped", plugin.held_unit)
    env = {"env_vars": {"PYTHONPATH": str(plugin.HERE)}}
    stop, killed = threading.Event(), {u: [] for u in units}
    killers = [threading.Thread(target=_kill_held, args=(plugin.HERE, u, stop, killed[u], n), daemon=True)
               for u, n in zip(units, (2, 1))]
    for k in killers:
        k.start()
    try:
        with _on_ray(cluster, runtime_env=env) as ex, pytest.raises(rep.ReportIncomplete) as info:
            rep.report(tmp_path / "r", preset="smoke", n_tasks=2, sections=units, progress=None, executor=ex)
    finally:
        stop.set()
        for k in killers:
            k.join()
    assert len(killed["rank-deficient"]) == 2 and len(killed["linear-check"]) == 1
    assert len(list(plugin.HERE.glob("held-linear-check-*"))) == 2  # killed once, then its retry ran
    assert list(info.value.failed) == ["rank-deficient"]
    assert info.value.failed["rank-deficient"].startswith("worker died (tried 2 times)")
    page = (tmp_path / "r" / "README.md").read_text()
    assert "Failed in this run, so not on the page: rank-deficient: worker died" in page and "linear-check on oscillator" in page
    assert not (tmp_path / "r" / "units" / "rank-deficient.json").exists()
    kept = (tmp_path / "r" / "units" / "linear-check.json").read_text()
    lines: list[str] = []
    with _on_ray(cluster, runtime_env=env) as ex:
        rep.report(tmp_path / "r", preset="smoke", n_tasks=2, sections=units, progress=lines.append, executor=ex, resume=True)
    assert any(line.startswith("[report] linear-check: kept") for line in lines)
    assert [line for line in lines if line.startswith("[ray] ")][-1].startswith("[ray] 1/1 finished: report rank-deficient")
    assert (tmp_path / "r" / "units" / "linear-check.json").read_text() == kept
    assert "Failed in this run" not in (tmp_path / "r" / "README.md").read_text()
    assert json.loads((tmp_path / "r" / "units" / "rank-deficient.json").read_text())["data"]["summary"]["methods"]["sedc"]["status"] == "ok"


def test_leaving_a_ray_run_early_cancels_the_rest(cluster, plugin, tmp_path) -> None:
    """Closing the iteration (what Ctrl-C does in the callers) cancels the unfinished tasks:
    the slow one never reaches its end."""
    mark = tmp_path / "slow-ran"
    tasks = [Task("quick", math.sqrt, (1.0,), "quick"), Task("slow", plugin.touch_later, (str(mark), 3.0), "slow")]
    with _on_ray(cluster, runtime_env={"env_vars": {"PYTHONPATH": str(plugin.HERE)}}) as ex:
        with closing(ex.run(tasks)) as it:
            assert next(it).key == "quick"
            _wait_for(Path(f"{mark}.started"))
        time.sleep(4.0)
    assert not mark.exists()


def _titled(title: str) -> list[int]:
    """Processes whose title (first word of the command line) is ``title``."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and (proc / "cmdline").read_bytes().split(b"\0")[0] == title.encode():
                found.append(int(proc.name))
        except OSError:
            pass
    return found


def test_ctrl_c_on_ray_cancels_the_running_task_and_keeps_what_finished(cluster, tmp_path, capsys) -> None:
    """SIGINT while ``sedc`` trains on the cluster: exit 130 with the command that resumes,
    ``pid``'s finished result on disk, nothing of ``sedc``, and its Ray task gone."""
    out = tmp_path / "run"

    def interrupt() -> None:
        deadline = time.time() + 120
        while time.time() < deadline:
            try:
                if "pid" in json.loads((out / "results.json").read_text())["methods"] and _titled("ray::oscillator seed 0: sedc"):
                    break
            except (OSError, ValueError, KeyError):
                pass
            time.sleep(0.1)
        time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGINT)

    # Python's own SIGINT handler, also where the runner was started with SIGINT ignored (in
    # the background of a shell), which Python then leaves ignored
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Thread(target=interrupt, daemon=True)
    timer.start()
    try:
        code = cli.main(["compare", "--system", "oscillator", "--methods", "pid,sedc", "--preset", "cpu", "--tasks", "3",
                         "--train-size", "100", "--executor", "ray", "--address", cluster.address, "--out", str(out), "--quiet"])
    finally:
        timer.join()
        signal.signal(signal.SIGINT, previous)
    err = capsys.readouterr().err
    assert code == 130, err[-3000:]
    assert "--resume" in err and "Traceback" not in err
    assert list(json.loads((out / "results.json").read_text())["methods"]) == ["pid"]
    assert not (out / "controls" / "sedc.npz").exists()
    deadline = time.time() + 20
    while _titled("ray::oscillator seed 0: sedc") and time.time() < deadline:
        time.sleep(0.2)
    assert not _titled("ray::oscillator seed 0: sedc")


def test_default_threads_leave_out_the_cpus_other_processes_keep_busy(monkeypatch) -> None:
    """`executors.default_threads`: the CPUs this process may use less the busy ones (rounded),
    within [1, cap]; 1 where the load cannot be read. `busy_cpus` reads a share of the CPUs."""
    monkeypatch.setattr(executors, "free_cpus", lambda: 8)
    for busy, want in ((0.0, 4), (3.4, 4), (4.6, 3), (6.5, 1), (7.9, 1), (12.0, 1), (None, 1)):
        monkeypatch.setattr(executors, "busy_cpus", lambda window=0.25, b=busy: b)
        assert executors.default_threads() == want, busy
    monkeypatch.setattr(executors, "busy_cpus", lambda window=0.25: 0.2)
    assert executors.default_threads(cap=16) == 8
    monkeypatch.undo()
    measured = executors.busy_cpus(0.05)
    if Path("/proc/stat").exists():
        assert measured is not None and 0.0 <= measured <= (os.cpu_count() or 1) + 1e-9
    else:
        assert measured is None


def test_command_line_threads_default_to_the_load_aware_count(monkeypatch) -> None:
    """Without ``--threads``: `default_threads` at preset cpu with one process, 1 with preset
    smoke or several processes; a given ``--threads`` is kept."""
    import argparse

    import torch

    before = torch.get_num_threads()
    monkeypatch.setattr(cli, "default_threads", lambda: 3)
    try:
        for preset, jobs, units, given, want in (("cpu", 1, 1, None, 3), ("smoke", 1, 1, None, 1), ("cpu", 2, 1, None, 1),
                                                  ("cpu", 1, 2, None, 1), ("cpu", 1, 1, 2, 2)):
            args = argparse.Namespace(preset=preset, jobs=jobs, units_at_once=units, threads=given)
            assert cli.set_threads(args) == want and args.threads == want and torch.get_num_threads() == want
    finally:
        torch.set_num_threads(before)


def test_local_tasks_of_one_group_never_run_at_once(plugin, tmp_path) -> None:
    """Two tasks of one group run one after the other while a task outside it runs beside
    them: with two workers, the second grouped task starts only after the first has ended."""
    marks = {k: tmp_path / k for k in ("a", "b", "free")}
    tasks = [Task("a", plugin.touch_once_started, (str(marks["a"]), str(marks["free"]), 0.5), "a", "memory"),
             Task("b", plugin.touch_later, (str(marks["b"]), 1.0), "b", "memory"),
             Task("free", plugin.touch_later, (str(marks["free"]), 0.2), "free")]
    lines: list[str] = []
    outcomes = {o.key: o for o in LocalExecutor(2).run(tasks, lines.append)}
    assert all(o.ok for o in outcomes.values())
    started = {k: Path(f"{m}.started").stat().st_mtime for k, m in marks.items()}
    ended = {k: m.stat().st_mtime for k, m in marks.items()}
    assert started["b"] >= ended["a"]
    assert started["free"] < ended["a"]
    assert lines[-1].endswith("0 running, 0 pending")


def _blas_threads() -> set[int]:
    from threadpoolctl import threadpool_info

    return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}


def _assert_blas_threads(n: int) -> None:
    """Every BLAS pool threadpoolctl finds runs ``n`` threads. An install may have none it can
    see (a NumPy built on a BLAS threadpoolctl does not know, such as Apple's Accelerate, or on
    no BLAS): there the check is skipped, visibly, rather than passed."""
    pools = _blas_threads()
    if not pools:
        pytest.skip("threadpoolctl finds no BLAS pool in this install: nothing to check")
    assert pools == {n}, pools


@pytest.fixture
def restored_threads():
    """Torch's thread count and the BLAS pools as they were before the test."""
    import torch
    from threadpoolctl import threadpool_limits

    before = torch.get_num_threads()
    with threadpool_limits(limits=None):
        yield
        torch.set_num_threads(before)


def test_machine_name_names_the_cpu_its_vector_kernels_and_torch() -> None:
    import torch

    from comparisons.executors import machine_name

    name = machine_name()
    model, capability, version = name.rsplit(", ", 2)
    assert model and capability == torch.backends.cpu.get_cpu_capability() and version == f"torch {torch.__version__}"


def test_set_threads_limits_torch_and_numpys_blas_and_refuses_a_bad_count(restored_threads) -> None:
    """The thread policy reaches NumPy's BLAS pool too: left at one thread per CPU, a NumPy
    product above OpenBLAS's threshold waits for a thread that shares its core with a busy
    process, as torch's threads did."""
    import torch

    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="threads must be a positive int"):
            executors.set_threads(bad)
    executors.set_threads(2)  # a count other than the one checked below, so that the call is seen to act
    assert torch.get_num_threads() == 2
    executors.set_threads(1)
    assert torch.get_num_threads() == 1
    _assert_blas_threads(1)


def test_the_command_lines_thread_count_reaches_blas(restored_threads) -> None:
    import argparse

    import torch

    assert cli.set_threads(argparse.Namespace(threads=1, jobs=1, preset="cpu")) == 1
    assert torch.get_num_threads() == 1
    _assert_blas_threads(1)
