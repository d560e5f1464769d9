"""Soak test: many runs against one coordinator, with faults, then a health check.

usage: python3 scripts/soak.py [--runs 200] [--parallel 4] [--seed 1] [--bin target/release]
       (scripts/soak.sh builds the release binaries and calls this)

Starts `strata up` on loopback over a fresh data dir, then keeps `--parallel` runs in flight
until `--runs` have been started. Each run is a short 2dNav job that draws one fate: left to
finish, its learner killed (SIGKILL) once it has a checkpoint, an actor killed, its learner
killed before its first checkpoint, or stopped with `strata run stop` while it trains. Every
run is watched to its end with `strata run watch` and then deleted with `strata run delete`.

At the end it checks what must hold: `PRAGMA integrity_check` of the registry is `ok`, no
learner or actor process of the data dir is left, no iceoryx2 shared memory (`/dev/shm`) or
metadata (`/tmp/iceoryx2`) entry made during the soak is left, the registry lists no run,
and the coordinator's RSS is near where it started. Prints one JSON summary and exits 1 when
a check failed.
"""

import argparse
import json
import os
import pathlib
import random
import signal
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter

REPO = pathlib.Path(__file__).resolve().parents[1]
EPOCHS = 20
FATES = ["finish", "kill_learner", "kill_actor", "kill_learner_early", "stop"]


def rss_kib(pid):
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def processes_of(url):
    """Pids of run processes (learners, actors) of the coordinator at `url`."""
    found = []
    for p in pathlib.Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            exe = os.readlink(p / "exe")
        except OSError:
            continue
        if not os.path.basename(exe).startswith(("strata-learner", "strata-actor")):
            continue
        try:
            cmdline = (p / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if url.encode() in cmdline:
            found.append(int(p.name))
    return found


def listing(path):
    try:
        return set(os.listdir(path))
    except FileNotFoundError:
        return set()


class Soak:
    def __init__(self, args):
        self.args = args
        self.bin = pathlib.Path(args.bin).resolve()
        self.data = pathlib.Path(tempfile.mkdtemp(prefix="strata-soak-"))
        self.rng = random.Random(args.seed)
        self.lock = threading.Lock()
        self.fates = Counter()
        self.faults = Counter()
        self.finals = Counter()
        self.errors = []

    def strata(self, *argv, check=True):
        out = subprocess.run(
            [self.bin / "strata", "run", "--coordinator", self.url, *argv],
            capture_output=True,
            text=True,
            timeout=600,
        )
        if check and out.returncode != 0:
            raise RuntimeError(f"strata run {' '.join(argv)}: rc {out.returncode}: {out.stderr}")
        return out

    def status(self, run):
        return json.loads(self.strata("--json", "status", str(run)).stdout)

    def pid(self, run, role):
        members = [m for m in self.status(run)["members"] if m["role"] == role]
        return members[0]["pid"] if members else None

    def wait_for(self, run, pred, timeout=120):
        end = time.time() + timeout
        while time.time() < end:
            s = self.status(run)
            if pred(s) or s["state"] not in ("PENDING", "RUNNING"):
                return s
            time.sleep(0.1)
        raise RuntimeError(f"run {run}: waited {timeout} s")

    def kill(self, pid, what):
        if pid is None:
            return
        try:
            os.kill(pid, signal.SIGKILL)
            with self.lock:
                self.faults[what] += 1
        except ProcessLookupError:
            pass

    def one_run(self, i):
        with self.lock:
            fate = self.rng.choice(FATES)
            actors = self.rng.choice([1, 2])
            at = self.rng.randint(2, EPOCHS - 4)
            self.fates[fate] += 1
        started = self.strata(
            "--json",
            "start",
            str(REPO / "configs/nav2d.toml"),
            "--name",
            f"soak-{i}-{fate}",
            "--actors",
            str(actors),
            "--set",
            f"train.epochs={EPOCHS}",
            "--set",
            "collect.steps_per_epoch=200",
            "--set",
            "sac.steps=16",
            "--set",
            "discriminator.steps=16",
            "--set",
            "eval.rollouts=8",
            "--set",
            "checkpoint.every=1",
            "--set",
            f"seed={i}",
        )
        run = json.loads(started.stdout)["id"]
        if fate == "kill_learner":
            self.wait_for(run, lambda s: s["epoch"] >= at and s["last_checkpoint"])
            self.kill(self.pid(run, "learner"), "learner")
        elif fate == "kill_learner_early":
            self.wait_for(run, lambda s: self.pid(run, "learner") is not None)
            self.kill(self.pid(run, "learner"), "learner")
        elif fate == "kill_actor":
            self.wait_for(run, lambda s: s["epoch"] >= at)
            self.kill(self.pid(run, "actor"), "actor")
        elif fate == "stop":
            self.wait_for(run, lambda s: s["epoch"] >= at)
            self.strata("stop", str(run), check=False)
        watched = self.strata("watch", str(run), check=False)
        final = self.status(run)["state"]
        with self.lock:
            self.finals[f"{fate}:{final}"] += 1
        if watched.returncode not in (0, 1, 3):
            raise RuntimeError(f"run {run}: watch rc {watched.returncode}: {watched.stderr}")
        self.strata("delete", str(run))

    def worker(self, queue):
        while True:
            with self.lock:
                if not queue:
                    return
                i = queue.pop()
            try:
                self.one_run(i)
            except Exception as e:  # noqa: BLE001 - every failure is reported in the summary
                with self.lock:
                    self.errors.append(f"run {i}: {e}")

    def main(self):
        shm_before = listing("/dev/shm")
        meta_before = listing("/tmp/iceoryx2")
        up = subprocess.Popen(
            [self.bin / "strata", "up", "--data-dir", self.data, "--listen", "127.0.0.1:0"],
            stdout=subprocess.PIPE,
            stderr=open(self.data.parent / f"{self.data.name}.log", "w"),
            text=True,
        )
        line = up.stdout.readline()
        self.url = "http://" + line.split("listening on ")[1].split()[0]
        coordinator = pathlib.Path(f"/proc/{up.pid}/task")
        coordinator_pid = up.pid
        time.sleep(1)
        rss_start = rss_kib(coordinator_pid)
        threads_start = len(list(coordinator.iterdir()))
        began = time.time()

        queue = list(range(self.args.runs, 0, -1))
        threads = [
            threading.Thread(target=self.worker, args=(queue,)) for _ in range(self.args.parallel)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        elapsed = time.time() - began
        time.sleep(2)
        rss_end = rss_kib(coordinator_pid)
        threads_end = len(list(coordinator.iterdir()))
        left = json.loads(self.strata("--json", "list").stdout)
        db = sqlite3.connect(f"file:{self.data / 'registry.db'}?mode=ro", uri=True)
        integrity = db.execute("PRAGMA integrity_check").fetchone()[0]
        db.close()
        orphans = processes_of(self.url)
        shm_left = sorted(n for n in listing("/dev/shm") - shm_before if n.startswith("iox2"))
        meta_left = sorted(listing("/tmp/iceoryx2") - meta_before)
        up.send_signal(signal.SIGTERM)
        up_rc = up.wait(timeout=60)

        summary = {
            "runs": sum(self.fates.values()),
            "parallel": self.args.parallel,
            "seconds": round(elapsed, 1),
            "fates": dict(self.fates),
            "faults_injected": dict(self.faults),
            "final_states": dict(sorted(self.finals.items())),
            "errors": self.errors,
            "runs_left_in_registry": len(left) if isinstance(left, list) else left,
            "integrity_check": integrity,
            "orphan_processes": orphans,
            "shm_left": shm_left,
            "iceoryx2_meta_left": meta_left,
            "coordinator_rss_kib": {"start": rss_start, "end": rss_end},
            "coordinator_threads": {"start": threads_start, "end": threads_end},
            "coordinator_exit": up_rc,
        }
        ok = (
            not self.errors
            and integrity == "ok"
            and not orphans
            and not shm_left
            and not meta_left
            and not left
            and rss_end < 2 * rss_start + 16 * 1024
            and up_rc == 0
        )
        summary["ok"] = ok
        print(json.dumps(summary, indent=2))
        return 0 if ok else 1


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--parallel", type=int, default=4)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--bin", default=str(REPO / "target/release"))
    sys.exit(Soak(p.parse_args()).main())


if __name__ == "__main__":
    main()
