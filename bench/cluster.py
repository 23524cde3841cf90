"""Cluster (issue 14): `--scheduler local:2` against `-j 2` on many small files plus a few
large ones, and the Dask scheduler's cost per task.

    .venv/bin/python bench/cluster.py [--small 10000] [--repeat 3] [--noop 20000]
    .venv/bin/python bench/cluster.py --goal      # only the goal: 3 interleaved rounds


1. The batch (bench/load.py's generator: 80% glTF in three layouts, 20% USDA, 50-file
   folders, plus 3 large files) is made under bench/_data/cluster (git-ignored, reused).
2. `rotclean clean BATCH -o OUT --json` with `-j 2` and with `--scheduler local:2`,
   interleaved (ABBA), ``--repeat`` times each: wall time, files/s, the cluster's overhead
   over `-j 2` (total, per file, as a share of the `-j 2` wall), median and best of the
   rounds, and the line ``GOAL ...: PASS/FAIL`` (overhead <= 10% of the `-j 2` wall, best
   of the rounds: on a shared machine each path's least disturbed run), peak RSS of the
   client process (with ``local:2`` it also runs the scheduler) and of the largest worker
   (sampled from /proc every 20 ms). The two runs' reports are compared (they must be the
   same lines, timings aside).
3. The same with one file per task (`files_per_task=1`, through the API) on the first
   ``--per-file`` files: why small files are grouped into tasks.
4. Scheduler cost: a `dask scheduler` and two `dask worker` processes (127.0.0.1), ``--noop``
   no-op tasks submitted at once: tasks/s end to end, and the scheduler process's CPU
   seconds per task (utime + stime from /proc), which bounds the tasks/s one scheduler
   sustains whatever the number of workers.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "samples"))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT))

import load  # noqa: E402  (bench/load.py: batch generator)

DATA = ROOT / "bench" / "_data" / "cluster"
BIN = Path(sys.executable).parent
TICK = os.sysconf("SC_CLK_TCK")


def make(n_small: int) -> Path:
    src = DATA / f"in-{n_small}"
    stamp = src / ".complete"
    if not stamp.exists():
        shutil.rmtree(src, ignore_errors=True)
        t0 = time.perf_counter()
        load.make_batch(src, n_small, n_big=3)
        stamp.write_text("")
        print(f"generated {n_small} + 3 files in {time.perf_counter() - t0:.1f} s -> {src}")
    return src


def _rss(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _group(pgid: int) -> list[int]:
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                if os.getpgid(int(p)) == pgid:
                    out.append(int(p))
            except OSError:
                pass
    return out


def _ticks(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(") ", 1)[1].split()
        return int(fields[11]) + int(fields[12])
    except (OSError, IndexError, ValueError):
        return 0


class Sampler(threading.Thread):
    """Peak RSS of the main process and of the largest other process of a group, and the
    CPU seconds of all of them (the last value seen per process, sampled every 20 ms): on
    a machine shared with other sessions, CPU seconds compare the two paths' cost better
    than wall time, which follows the share of the cores the run gets."""

    def __init__(self, pgid: int):
        super().__init__(daemon=True)
        self.pgid, self.main, self.worker = pgid, 0, 0
        self.ticks: dict[int, int] = {}
        self.stop = threading.Event()

    @property
    def cpu(self) -> float:
        return sum(self.ticks.values()) / TICK

    def run(self):
        while not self.stop.is_set():
            for pid in _group(self.pgid):
                r = _rss(pid)
                self.ticks[pid] = max(self.ticks.get(pid, 0), _ticks(pid))
                if pid == self.pgid:
                    self.main = max(self.main, r)
                else:
                    self.worker = max(self.worker, r)
            time.sleep(0.02)


def run_cli(src: Path, out: Path, how: list[str]) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    t0 = time.perf_counter()
    p = subprocess.Popen([str(BIN / "rotclean"), "clean", str(src), "-o", str(out), "--json",
                          *how], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    s = Sampler(p.pid)
    s.start()
    stdout, stderr = p.communicate()
    wall = time.perf_counter() - t0
    s.stop.set()
    s.join()
    reps = [json.loads(x) for x in stdout.splitlines() if x.strip()]
    return {"exit": p.returncode, "wall": wall, "main_rss": s.main, "worker_rss": s.worker,
            "cpu": s.cpu,
            "reports": reps, "summary": stderr.strip().splitlines()[-1:]}


def _norm(reps, out: Path):
    keep = []
    for d in reps:
        d = dict(d)
        d.pop("elapsed", None)
        d["output"] = (d["output"] or "").replace(str(out), "OUT")
        keep.append(json.dumps(d, sort_keys=True))
    return keep


def run_api_per_file(src: Path, out: Path, n: int) -> dict:
    """The first ``n`` files with one task per file and with the automatic grouping."""
    code = f"""
import sys, time, json
sys.path.insert(0, {str(ROOT)!r})
from pipeline import batch, cluster
def main():
    files = [s for s, _, _ in batch.discover([{str(src)!r}])][:{n}]
    res = {{}}
    with cluster.connect("local:2") as client:
        for fpt in (1, None):
            out = {str(out)!r} + ("-1" if fpt == 1 else "-auto")
            jobs = batch.plan(files, out)
            t0 = time.perf_counter()
            reps = list(cluster.iter_clean(client, jobs, files_per_task=fpt))
            res[str(fpt)] = [time.perf_counter() - t0, len(reps)]
    print(json.dumps(res))
if __name__ == "__main__":
    main()
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(p.stderr)
    return json.loads(p.stdout.strip().splitlines()[-1])


def run_api_warm(src: Path, out: Path) -> dict:
    """The whole batch on a local:2 cluster that is already up and has run a few files
    (start-up and first imports excluded): the per-file cost of the cluster path alone."""
    code = f"""
import sys, time, json, shutil
sys.path.insert(0, {str(ROOT)!r})
from pipeline import batch, cluster
def main():
    files = [s for s, _, _ in batch.discover([{str(src)!r}])]
    with cluster.connect("local:2") as client:
        list(cluster.iter_clean(client, batch.plan(files[:40], {str(out)!r} + "-warmup")))
        jobs = batch.plan(files, {str(out)!r})
        t0 = time.perf_counter()
        n = sum(1 for _ in cluster.iter_clean(client, jobs))
        print(json.dumps([time.perf_counter() - t0, n]))
if __name__ == "__main__":
    main()
"""
    shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(str(out) + "-warmup", ignore_errors=True)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(p.stderr)
    wall, n = json.loads(p.stdout.strip().splitlines()[-1])
    return {"wall": wall, "n": n}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(") ", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def noop(i):
    return i


def scheduler_cost(n_tasks: int, tmp: Path) -> dict:
    """No-op tasks on a separate scheduler process with two worker processes."""
    from distributed import Client
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    tmp.mkdir(parents=True, exist_ok=True)
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True, cwd=tmp)]
    for i in range(2):
        procs.append(subprocess.Popen([str(BIN / "dask"), "worker", addr, "--nthreads", "1",
                                       "--no-dashboard", "--host", "127.0.0.1",
                                       "--local-directory", str(tmp / f"w{i}")],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                      start_new_session=True, cwd=tmp))
    try:
        with Client(addr, timeout="60s", set_as_default=False) as c:
            c.wait_for_workers(2, timeout=120)
            c.gather(c.map(noop, range(200), pure=False))           # warm up
            res = {}
            for label, n in (("warm", 2000), ("full", n_tasks)):
                cpu0 = _cpu(procs[0].pid)
                t0 = time.perf_counter()
                futs = c.map(noop, range(n), pure=False)
                c.gather(futs)
                wall = time.perf_counter() - t0
                cpu = _cpu(procs[0].pid) - cpu0
                del futs
                res[label] = {"n": n, "wall": wall, "tasks_s": n / wall, "sched_cpu_s": cpu,
                              "sched_us_task": cpu / n * 1e6}
            res["scheduler_rss"] = _rss(procs[0].pid)
            return res
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--small", type=int, default=10_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--goal", action="store_true",
                    help="only the -j 2 / local:2 rounds and the goal line (as --per-file 0 "
                         "--noop 0 --no-warm)")
    ap.add_argument("--per-file", type=int, default=2000,
                    help="files for the one-task-per-file comparison (0: skip)")
    ap.add_argument("--noop", type=int, default=20_000, help="no-op tasks (0: skip)")
    ap.add_argument("--no-warm", action="store_true",
                    help="skip the batch on an already started cluster")
    a = ap.parse_args(argv)
    if a.goal:
        a.per_file, a.noop, a.no_warm = 0, 0, True
    src = make(a.small)
    n_files = a.small + 3
    size = sum(p.stat().st_size for p in src.rglob("*") if p.is_file())
    print(f"batch: {n_files} files, {size / 1e6:.0f} MB, machine: {os.cpu_count()} CPUs")
    out = DATA / "out"
    runs = {"-j 2": [], "local:2": []}
    ok = True
    modes = (("-j 2", ["-j", "2"]), ("local:2", ["--scheduler", "local:2"]))
    for r in range(a.repeat):
        for name, how in (modes if r % 2 == 0 else modes[::-1]):   # ABBA: drift cancels
            res = run_cli(src, out, how)
            runs[name].append(res)
            print(f"  run {r + 1} {name:8s} {res['wall']:7.2f} s  {n_files / res['wall']:7.0f} "
                  f"files/s  client {res['main_rss'] / 1e6:5.0f} MB  largest worker "
                  f"{res['worker_rss'] / 1e6:5.0f} MB  CPU {res['cpu']:6.1f} s  exit {res['exit']}  "
                  f"{' '.join(res['summary'])}")
            if len(res["reports"]) != n_files or res["exit"] != 0:
                print(f"  FAIL: {len(res['reports'])} reports, exit {res['exit']}")
                ok = False
        if _norm(runs["-j 2"][-1]["reports"], out) != _norm(runs["local:2"][-1]["reports"], out):
            print("  FAIL: the two runs' reports differ")
            ok = False
    lw = [r["wall"] for r in runs["-j 2"]]
    cw = [r["wall"] for r in runs["local:2"]]
    lc = [r["cpu"] for r in runs["-j 2"]]
    cc = [r["cpu"] for r in runs["local:2"]]
    for how, f in (("median", statistics.median), ("best", min)):
        print(f"{how} of {a.repeat}: wall -j 2 {f(lw):.2f} s ({n_files / f(lw):.0f} files/s), "
              f"local:2 {f(cw):.2f} s ({n_files / f(cw):.0f} files/s), overhead "
              f"{f(cw) - f(lw):+.2f} s = {(f(cw) - f(lw)) / n_files * 1e3:+.3f} ms per file = "
              f"{(f(cw) / f(lw) - 1) * 100:+.1f}%; CPU seconds (all processes) -j 2 "
              f"{f(lc):.1f} s, local:2 {f(cc):.1f} s ({(f(cc) / f(lc) - 1) * 100:+.1f}%, "
              f"{(f(cc) - f(lc)) / n_files * 1e3:+.2f} ms per file)")
    # the goal line: best of the interleaved rounds (each path's least disturbed run)
    over = min(cw) - min(lw)
    print(f"GOAL cluster overhead <= 10% of the -j 2 wall: {over:+.2f} s = "
          f"{over / min(lw) * 100:+.1f}% (best of {a.repeat}: -j 2 {min(lw):.2f} s, local:2 "
          f"{min(cw):.2f} s; CPU {(min(cc) / min(lc) - 1) * 100:+.1f}%): "
          f"{'PASS' if over <= 0.10 * min(lw) else 'FAIL'}")
    print(f"peak RSS: client+scheduler {max(r['main_rss'] for r in runs['local:2']) / 1e6:.0f} MB"
          f" (-j 2 parent {max(r['main_rss'] for r in runs['-j 2']) / 1e6:.0f} MB), largest "
          f"worker {max(r['worker_rss'] for r in runs['local:2']) / 1e6:.0f} MB (-j 2 worker "
          f"{max(r['worker_rss'] for r in runs['-j 2']) / 1e6:.0f} MB)")
    if not a.no_warm:
        w = run_api_warm(src, DATA / "out-warm")
        print(f"on a local:2 cluster already up (start-up and first imports excluded): "
              f"{w['wall']:.2f} s for {w['n']} files ({w['n'] / w['wall']:.0f} files/s), "
              f"{(w['wall'] / statistics.median(lw) - 1) * 100:+.1f}% of the -j 2 median wall (which "
              f"includes the pool's start-up)")
    if a.per_file:
        pf = run_api_per_file(src, DATA / "out-api", a.per_file)
        one, auto = pf["1"][0], pf["None"][0]
        print(f"first {a.per_file} files on one local:2 cluster: one task per file {one:.2f} s"
              f", grouped (automatic) {auto:.2f} s: {(one - auto) / a.per_file * 1e3:.2f} ms "
              f"more per file with a task each")
    if a.noop:
        sc = scheduler_cost(a.noop, DATA / "noop")
        for k in ("warm", "full"):
            s = sc[k]
            print(f"no-op tasks ({k}): {s['n']} in {s['wall']:.2f} s = {s['tasks_s']:.0f} "
                  f"tasks/s end to end; scheduler CPU {s['sched_cpu_s']:.2f} s = "
                  f"{s['sched_us_task']:.0f} us per task (one scheduler core sustains "
                  f"~{1e6 / s['sched_us_task']:.0f} tasks/s)")
        print(f"scheduler RSS after {sc['full']['n']} tasks: {sc['scheduler_rss'] / 1e6:.0f} MB")
    shutil.rmtree(out, ignore_errors=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
