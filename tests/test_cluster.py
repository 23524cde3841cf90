"""Batches on Dask distributed, with real components: a `dask scheduler` and two
`dask worker` processes on 127.0.0.1 (separate processes, free ports), the shared assets
and generated files. Results must equal `-j 1`; a worker killed in the middle of a file,
an unreachable scheduler, Ctrl-C and a worker that cannot read an input are exercised for
real. The worker preload tests/cluster_hook.py holds the write of an output named *HOLD*
until the test releases it, so kills and Ctrl-C land while a file is being written."""
from __future__ import annotations

import collections
import contextlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

import pipeline
from pipeline import batch, cluster
from pipeline.errors import MissingDependencyError, OptionError
from pipeline.io.atomic import TMP_MARKER

from helpers import ROOT, SHARED_ASSETS
from helpers.cli import run, json_lines, flipped_glb, bad_file, tree_digests, without_timing

import synth_gltf  # noqa: E402  (samples/, put on sys.path by helpers)
import synth_usd  # noqa: E402

from distributed import Client  # noqa: E402  (the dask extra is a test dependency)

BIN = Path(sys.executable).parent
DASK = str(BIN / "dask")
ROTCLEAN = str(BIN / "rotclean")
HOOK = Path(__file__).with_name("cluster_hook.py")
ASSETS_REL = "../shared/assets"          # relative to the repository root, as CI places it
WAIT = 180.0                              # generous bound for events on a loaded machine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(cond, what: str, timeout: float = WAIT):
    """Poll ``cond()`` until true (waiting for an event, not a fixed sleep)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout:.0f}s waiting for {what}")


class DaskProcesses:
    """A scheduler and two workers (with nannies: a killed worker process is restarted)."""

    def __init__(self, root: Path):
        self.root = root
        self.flags = root / "flags"
        self.flags.mkdir()
        (root / "elsewhere").mkdir()        # the workers' cwd: not the client's
        self.procs: list[subprocess.Popen] = []
        self.logs = []
        self.env = dict(os.environ, ROTCLEAN_TEST_FLAGS=str(self.flags))
        port = _free_port()
        self.address = f"tcp://127.0.0.1:{port}"
        self._spawn("scheduler", [DASK, "scheduler", "--host", "127.0.0.1", "--port",
                                  str(port), "--no-dashboard"])
        for name in ("w1", "w2"):
            self._spawn(name, [DASK, "worker", self.address, "--name", name, "--nthreads",
                               "1", "--host", "127.0.0.1", "--no-dashboard", "--preload",
                               str(HOOK), "--local-directory", str(root / f"dir-{name}")])
        self.client = Client(self.address, timeout="60s", set_as_default=False)
        self.ready()

    def _spawn(self, name, cmd):
        log = open(self.root / f"{name}.log", "wb")
        self.logs.append(log)
        self.procs.append(subprocess.Popen(cmd, cwd=self.root / "elsewhere", env=self.env,
                                           stdout=log, stderr=subprocess.STDOUT,
                                           start_new_session=True))

    def ready(self):
        """Both workers up (after a kill, the nanny restarts the worker process)."""
        self.client.wait_for_workers(2, timeout=WAIT)
        _wait_for(lambda: len(self.client.nthreads()) == 2, "two workers")

    def close(self):
        with contextlib.suppress(Exception):
            self.client.close()
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(self.procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
        for log in self.logs:
            log.close()


@pytest.fixture(scope="session")
def dask_procs(tmp_path_factory):
    procs = DaskProcesses(tmp_path_factory.mktemp("dask"))
    try:
        yield procs
    finally:
        procs.close()


@pytest.fixture(scope="session")
def generated(tmp_path_factory) -> Path:
    """Generated inputs: the synth glTF and USD sample sets, mocap chains, a broken file."""
    root = tmp_path_factory.mktemp("gen")
    synth_gltf.generate_all(root / "gltf")
    synth_usd.generate(root / "usd")
    for i in range(6):
        flipped_glb(root / "chains" / f"chain{i}.glb", seed=40 + i)
    bad_file(root / "chains" / "m_broken.glb")
    return root


_USD_REF = re.compile(r"(\.usd[acz]?@?)</[^>]*>")


def normalized(text: str, out: Path) -> list[dict]:
    """JSON report lines without timings, the output folder as OUT. USD's messages about
    unresolvable arcs name one of several failing references, not always the same one
    even between two -j 1 runs: the prim path after a layer name is blanked."""
    text = _USD_REF.sub(r"\1<...>", text.replace(str(out), "OUT"))
    return [without_timing(d) for d in json_lines(text)]


def reports_normalized(reps, out: Path) -> list[dict]:
    return normalized("\n".join(r.to_json() for r in reps), out)


def no_temporaries(root: Path) -> list[str]:
    return [str(p) for p in root.rglob("*") if TMP_MARKER in p.name or "rotclean-usdz" in p.name]


# ----------------------------------------------------------------------------- results
def test_clean_on_cluster_equals_jobs_1(dask_procs, generated, tmp_path, monkeypatch):
    dask_procs.ready()
    monkeypatch.chdir(ROOT)                 # inputs as relative paths; workers run elsewhere
    assert Path(ASSETS_REL).is_dir()
    ins = [ASSETS_REL, str(generated)]
    o1, o2 = tmp_path / "o1", tmp_path / "o2"
    r1 = run("clean", *ins, "-o", o1, "--json", "-j", "1")
    r2 = run("clean", *ins, "-o", o2, "--json", "--scheduler", dask_procs.address)
    assert r1.exit_code == r2.exit_code == 1, r2.stderr[-2000:]
    rep1, rep2 = normalized(r1.stdout, o1), normalized(r2.stdout, o2)
    assert rep1 == rep2                     # same lines, same (input) order
    assert len(rep1) > 90
    assert {d["status"] for d in rep1} == {"ok", "error"}
    assert all(d["input"].startswith((ASSETS_REL, str(generated))) for d in rep2)
    d1, d2 = tree_digests(o1), tree_digests(o2)
    assert d1 == d2                         # USDZ member by member
    assert any("!" in k for k in d1) and len(d1) > 80
    assert no_temporaries(o2) == []
    summary = [ln for ln in r2.stderr.splitlines() if not ln.startswith("rotclean: error:")]
    assert len(summary) == 1 and f"{len(rep1)} files" in summary[0]
    errors = lambda r: sorted(_USD_REF.sub("", ln) for ln in r.stderr.splitlines()
                              if ln.startswith("rotclean: error:"))
    assert errors(r1) == errors(r2) and len(errors(r1)) >= 2


def test_inspect_and_check_on_cluster_equal_jobs_1(dask_procs, generated, monkeypatch):
    dask_procs.ready()
    monkeypatch.chdir(ROOT)
    ins = [ASSETS_REL, str(generated)]
    for cmd in ("inspect", "check"):
        r1 = run(cmd, *ins, "--json", "-j", "1")
        r2 = run(cmd, *ins, "--json", "--scheduler", dask_procs.address)
        assert r1.exit_code == r2.exit_code == 1
        assert normalized(r1.stdout, ROOT) == normalized(r2.stdout, ROOT)
    r = run("check", str(generated / "gltf"), "--scheduler", dask_procs.address)
    assert r.exit_code == 1 and "sign_flips" in r.stdout


def test_local_cluster_option(generated, tmp_path):
    ins = [str(generated / "chains"), str(generated / "usd")]
    r1 = run("clean", *ins, "-o", tmp_path / "o1", "--json", "-j", "1")
    r2 = run("clean", *ins, "-o", tmp_path / "o2", "--json", "--scheduler", "local:2")
    assert r1.exit_code == r2.exit_code == 1
    assert normalized(r1.stdout, tmp_path / "o1") == normalized(r2.stdout, tmp_path / "o2")
    assert tree_digests(tmp_path / "o1") == tree_digests(tmp_path / "o2")


def test_local_workers_have_the_clean_path_imported_before_their_first_task():
    """local:N workers are forks of a forkserver that imported Dask and the clean path
    once (cluster.prepare / connect); the preload imports what is missing."""
    cluster.prepare("local:2")
    with cluster.connect("local:2") as client:
        seen = client.run(lambda: ([m for m in cluster.CLEAN_PATH if m in sys.modules],
                                   os.getppid()))
    assert len(seen) == 2
    assert all(mods == list(cluster.CLEAN_PATH) for mods, _ in seen.values())
    (parent,) = {ppid for _, ppid in seen.values()}
    cmdline = Path(f"/proc/{parent}/cmdline").read_bytes().replace(b"\0", b" ")
    assert parent != os.getpid() and b"forkserver" in cmdline, cmdline


def _forked_workers() -> set[int]:
    """Live processes forked by this process's multiprocessing forkserver (local:N workers)."""
    import psutil
    out = set()
    for p in psutil.Process().children(recursive=True):
        with contextlib.suppress(psutil.Error):
            parent = p.parent()
            if (parent is not None and parent.pid != os.getpid() and p.status() != "zombie"
                    and "forkserver" in " ".join(parent.cmdline())):
                out.add(p.pid)
    return out


def test_prepare_starts_the_local_cluster_that_connect_takes(tmp_path):
    """The CLI calls cluster.prepare before planning: the LocalCluster starts meanwhile and
    connect uses it; a planning failure closes it (no worker processes left)."""
    before = _forked_workers()
    cluster.prepare("local:1")
    started = _wait_for(lambda: _forked_workers() - before, "the prepared worker")
    with cluster.connect("local:1") as client:
        (pid,) = client.run(os.getpid).values()
    assert {pid} == started
    _wait_for(lambda: not _forked_workers() - before, "the worker to exit")
    f = flipped_glb(tmp_path / "a.glb")
    with pytest.raises(OptionError, match="is an input"):
        cluster.run_clean([f, tmp_path], tmp_path, scheduler="local:1")
    _wait_for(lambda: not _forked_workers() - before, "the discarded cluster's worker to exit")


def test_files_above_the_task_size_run_first_and_reports_keep_input_order(tmp_path,
                                                                          monkeypatch):
    files = [flipped_glb(tmp_path / "in" / f"f{i}.glb", seed=i, keys=40) for i in range(6)]
    files.append(flipped_glb(tmp_path / "in" / "g_large.glb", seed=9, keys=400))
    monkeypatch.setattr(cluster, "BYTES_PER_TASK", files[-1].stat().st_size - 1)
    arrived = []
    with cluster.connect("local:1") as client:
        reps = list(pipeline.clean_many(files, tmp_path / "out", client=client,
                                        on_result=arrived.append))
    assert [r.input for r in reps] == [str(f) for f in files]
    assert arrived[0].input == str(files[-1])             # the large file's task ran first
    assert sorted(r.input for r in arrived) == sorted(r.input for r in reps)


# ----------------------------------------------------------------------------- faults
def test_worker_killed_mid_file_is_rerun(dask_procs, generated, tmp_path):
    """kill -9 of the worker while it writes c_HOLD.glb (its temporary file exists, the
    two files before it in the same task are already written): the task runs again on
    the other worker; every file is reported once, outputs equal -j 1, no temporaries."""
    dask_procs.ready()
    k = tmp_path / "k"
    direct = [flipped_glb(k / n, seed=60 + i)
              for i, n in enumerate(["a.glb", "b.glb", "c_HOLD.glb", "d.glb"])]
    ins = [*direct, SHARED_ASSETS, generated]
    o1, o2 = tmp_path / "o1", tmp_path / "o2"
    ref = list(pipeline.clean_many(ins, o1, jobs=1))
    got, failed = {}, []

    def consume():
        try:
            got["reps"] = list(pipeline.clean_many(ins, o2, client=dask_procs.client,
                                                   files_per_task=4))
        except BaseException as exc:  # reported by the main thread's assertions
            failed.append(exc)

    t = threading.Thread(target=consume, daemon=True)
    t.start()
    started = dask_procs.flags / "started-c_HOLD.glb"
    _wait_for(started.exists, "the worker to start writing c_HOLD.glb")
    pid, tmp = started.read_text().split()
    assert Path(tmp).exists() and TMP_MARKER in Path(tmp).name     # mid-write
    assert (o2 / "a.glb").exists() and (o2 / "b.glb").exists()     # same task, done
    os.kill(int(pid), signal.SIGKILL)
    (dask_procs.flags / "release-c_HOLD.glb").write_text("")
    t.join(timeout=WAIT)
    assert not t.is_alive() and not failed, failed
    reps = got["reps"]
    counts = collections.Counter(r.input for r in reps)
    assert set(counts.values()) == {1} and len(counts) == len(ref)
    assert reports_normalized(reps, o2) == reports_normalized(ref, o1)
    assert [r.status for r in reps[:4]] == ["ok"] * 4               # no "output exists"
    assert not Path(tmp).exists()                                    # the dead worker's temp
    assert no_temporaries(o2) == []
    assert tree_digests(o1) == tree_digests(o2)


def test_scheduler_unreachable_exits_2_and_writes_nothing(generated, tmp_path):
    port = _free_port()                     # nothing listens there
    out = tmp_path / "out"
    env = dict(os.environ, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="3s")
    p = subprocess.run([ROTCLEAN, "clean", str(generated / "chains"), "-o", str(out),
                        "--scheduler", f"tcp://127.0.0.1:{port}"],
                       capture_output=True, text=True, env=env, timeout=WAIT)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith(f"rotclean: error: cannot reach the Dask scheduler at "
                               f"tcp://127.0.0.1:{port}")
    assert "Traceback" not in p.stderr and p.stdout == ""
    assert not out.exists()


def test_ctrl_c_cancels_pending_and_leaves_no_temporaries(generated, tmp_path):
    """SIGINT to the process group (as a terminal's Ctrl-C) of `rotclean clean
    --scheduler local:2` while a file is held mid-write: exit 130, the running file
    completes, every output present is complete, no temporary files."""
    src = tmp_path / "in"
    flipped_glb(src / "a_HOLD.glb", seed=90)
    for i in range(40):
        flipped_glb(src / f"f{i:02d}.glb", seed=100 + i, keys=60)
    o1, o2 = tmp_path / "o1", tmp_path / "o2"
    assert run("clean", src, "-o", o1, "-j", "1").exit_code == 0
    flags = tmp_path / "flags"
    flags.mkdir()
    env = dict(os.environ, ROTCLEAN_TEST_FLAGS=str(flags),
               DASK_DISTRIBUTED__WORKER__PRELOAD=json.dumps([str(HOOK)]))
    p = subprocess.Popen([ROTCLEAN, "clean", str(src), "-o", str(o2), "--scheduler",
                          "local:2"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        _wait_for(lambda: (flags / "started-a_HOLD.glb").exists() or p.poll() is not None,
                  "a worker to start writing a_HOLD.glb")
        assert p.poll() is None, p.communicate()
        os.killpg(p.pid, signal.SIGINT)
        (flags / "release-a_HOLD.glb").write_text("")
        out, err = p.communicate(timeout=WAIT)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err
    assert "rotclean: error: interrupted" in err and "Traceback" not in err
    assert no_temporaries(o2) == []
    ref, got = tree_digests(o1), tree_digests(o2)
    assert "a_HOLD.glb" in got                   # the running file finished its write
    assert all(ref[k] == v for k, v in got.items())


def _our_tasks(client) -> dict:
    """rotclean's tasks on the scheduler and their states (the probe travels by value)."""
    def probe(dask_scheduler=None):
        return {str(k): ts.state for k, ts in dask_scheduler.tasks.items()
                if str(k).startswith("rotclean-clean-")}
    return client.run_on_scheduler(probe)


def test_ctrl_c_waits_for_running_tasks_and_cancels_the_rest(dask_procs, tmp_path):
    """Both workers held mid-write, then Ctrl-C to the client: once the scheduler holds
    only the tasks already on the workers (the rest cancelled), the holds are released;
    those tasks finish their writes, nothing else is written, exit 130, no temporaries."""
    dask_procs.ready()
    src = tmp_path / "in"
    groups = cluster.chunk([0] * 48, threads=2)  # the automatic tasks: each starts with HOLD
    starts = {g[0] for g in groups}
    names = [f"f{i:02d}{'_HOLD' if i in starts else ''}.glb" for i in range(48)]
    for i, n in enumerate(names):
        flipped_glb(src / n, seed=200 + i, keys=60)
    o1, o2 = tmp_path / "o1", tmp_path / "o2"
    assert run("clean", src, "-o", o1, "-j", "1").exit_code == 0
    flags = dask_procs.flags
    p = subprocess.Popen([ROTCLEAN, "clean", str(src), "-o", str(o2), "--scheduler",
                          dask_procs.address], env=dask_procs.env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        held = lambda: [n for n in names if (flags / f"started-{n}").exists()]
        _wait_for(lambda: len(held()) == 2 or p.poll() is not None, "both workers held")
        assert p.poll() is None and len(held()) == 2
        os.killpg(p.pid, signal.SIGINT)
        _wait_for(lambda: set(_our_tasks(dask_procs.client).values())
                  <= {"processing"}, "the tasks not on a worker to be cancelled")
        for n in names:
            (flags / f"release-{n}").write_text("")
        out, err = p.communicate(timeout=WAIT)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err
    assert err.strip().splitlines()[-1] == "rotclean: error: interrupted"
    ref, got = tree_digests(o1), tree_digests(o2)
    assert set(held()) <= set(got)                  # the held files completed
    on_workers = sum(len(g) for g in groups[:4])   # running and next, on each worker
    assert len(got) <= on_workers < len(ref)        # at most the tasks on the workers
    assert all(ref[k] == v for k, v in got.items())
    assert no_temporaries(o2) == []
    _wait_for(lambda: not _our_tasks(dask_procs.client), "a clean scheduler")


def test_worker_that_cannot_read_an_input_reports_it_and_the_batch_goes_on(dask_procs,
                                                                           tmp_path):
    dask_procs.ready()
    files = [flipped_glb(tmp_path / "in" / f"{n}.glb", seed=i) for i, n in enumerate("abc")]
    it = pipeline.clean_many(files, tmp_path / "out", client=dask_procs.client)
    files[1].unlink()                   # planned by the client, gone when the worker looks
    reps = list(it)
    assert [Path(r.input).name for r in reps] == ["a.glb", "b.glb", "c.glb"]
    assert [r.status for r in reps] == ["ok", "error", "ok"]
    err = reps[1].error
    assert "\n" not in err and err.startswith(f"{files[1]}: cannot read the input on worker ")
    workers = set(dask_procs.client.nthreads())
    assert any(f"worker {w}:" in err for w in workers), (err, workers)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.glb", "c.glb"]


# ----------------------------------------------------------------------------- API, options
def test_clean_many_without_client_is_the_local_pool(tmp_path):
    files = [flipped_glb(tmp_path / "in" / n, seed=i) for i, n in enumerate(["b.glb", "a.glb",
                                                                             "c.glb"])]
    seen = []
    it = pipeline.clean_many(files, tmp_path / "o2", jobs=2, on_result=seen.append,
                             resample="slerp", fps=24)
    assert not (tmp_path / "o2").exists()           # planned, not started
    reps = list(it)
    ref = batch.run_clean(files, tmp_path / "o1", jobs=1,
                          options=pipeline.CleanOptions(resample="slerp", fps=24))
    assert [r.input for r in reps] == [str(f) for f in files]
    assert sorted(r.input for r in seen) == sorted(r.input for r in reps)
    assert reports_normalized(reps, tmp_path / "o2") == reports_normalized(ref, tmp_path / "o1")
    assert tree_digests(tmp_path / "o1") == tree_digests(tmp_path / "o2")
    with pytest.raises(OptionError):
        pipeline.clean_many(files, tmp_path / "o3", in_place=True)
    with pytest.raises(OptionError):
        pipeline.clean_many(files, tmp_path / "o3", fps=-1, resample="slerp")


def test_missing_extra_is_one_line_naming_it(tmp_path, monkeypatch):
    f = flipped_glb(tmp_path / "a.glb")
    monkeypatch.setitem(sys.modules, "distributed", None)   # as if not installed
    r = run("clean", f, "-o", tmp_path / "out", "--scheduler", "local:1")
    assert r.exit_code == 1
    assert r.stderr.count("\n") == 1 and "rotclean[dask]" in r.stderr
    assert r.stderr.startswith("rotclean: error: --scheduler needs Dask distributed")
    assert not (tmp_path / "out").exists()
    with pytest.raises(MissingDependencyError, match=r"rotclean\[dask\]"):
        pipeline.clean_many([f], tmp_path / "out", client=object())


def test_scheduler_option_rules(tmp_path):
    f = flipped_glb(tmp_path / "a.glb")
    assert cluster.parse_scheduler("local") == ("local", None)
    assert cluster.parse_scheduler("local:3") == ("local", 3)
    assert cluster.parse_scheduler("tcp://10.0.0.1:8786") == ("address", "tcp://10.0.0.1:8786")
    assert cluster.parse_scheduler("sched:8786") == ("address", "tcp://sched:8786")
    for bad in ("local:0", "local:x", "8786", "tcp:/x"):
        with pytest.raises(OptionError):
            cluster.parse_scheduler(bad)
    r = run("clean", f, "-o", tmp_path / "o.glb", "-j", "2", "--scheduler", "local:2")
    assert r.exit_code == 2 and "--scheduler" in r.stderr
    r = run("inspect", f, "--scheduler", "local:zero")
    assert r.exit_code == 2 and "local:N" in r.stderr


def test_the_pickled_sibling_map_is_unpickled_once_per_batch():
    import pickle
    blob = pickle.dumps({"/in/a.usda": "/out/a.usda"})
    first = cluster._siblings(blob)
    assert first == {"/in/a.usda": "/out/a.usda"}
    assert cluster._siblings(blob) is first           # the same scattered bytes: same map
    other = cluster._siblings(pickle.dumps({"/in/b.usda": "/out/b.usda"}))
    assert other == {"/in/b.usda": "/out/b.usda"}
    assert cluster._siblings(None) is None


def test_chunks_keep_order_cap_files_and_bytes():
    big = cluster.BYTES_PER_TASK
    sizes = [10] * 50 + [big + 1] + [10] * 5 + [None, big // 2, big // 2, 10]
    for per in (None, 1, 7, 1000):
        groups = cluster.chunk(sizes, threads=2, files_per_task=per)
        assert [i for g in groups for i in g] == list(range(len(sizes)))
        assert [50] in groups                               # the big file alone
        assert all(sum(sizes[i] or 0 for i in g) <= big or len(g) == 1 for g in groups)
        if per is not None:
            assert max(len(g) for g in groups) <= per
    auto = [len(g) for g in cluster.chunk([10] * 10_000, threads=2)]
    assert max(auto) == cluster.MAX_FILES_PER_TASK and sum(auto) == 10_000
    assert auto == sorted(auto, reverse=True) and auto[-4:] == [1] * 4    # guided: shrinking
    assert len(auto) < 2 * 10_000 / cluster.MAX_FILES_PER_TASK
    # each task takes the files left over TASKS_PER_THREAD tasks a thread
    assert [len(g) for g in cluster.chunk([10] * 40, threads=2)] == [10, 8, 6, 4, 3, 3, 2,
                                                                      1, 1, 1, 1]
    assert [len(g) for g in cluster.chunk([10] * 40, threads=4)] == [5, 5, 4, 4, 3, 3, 2,
                                                                      2, 2, 2] + [1] * 8
    assert cluster.chunk([], threads=2) == [] and cluster.chunk([5], threads=2) == [[0]]
    with pytest.raises(OptionError):
        cluster.chunk([1], threads=1, files_per_task=0)
