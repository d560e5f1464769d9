#!/usr/bin/env python3
"""Env steps per second of a nav2d run on the compose cluster against `strata up`, with the
same actor counts, in one run on one machine. Prints JSON.

usage: benches/compose_cluster.py [--actors 1,2,4] [--epochs 6] [--image strata:bench]

For every actor count N it runs the same nav2d config (train.epochs = --epochs, evaluation
only in the last) three ways:

  up            `strata up` on this host: learner and actors forked, shared memory
  compose-shm   deploy/docker-compose.yml: a learner container and N actor containers that
                share its /dev/shm and iceoryx2 root (shared memory between containers)
  compose-grpc  the same with N `remote-actor` containers, which share no memory with the
                learner and stream transitions and weights over gRPC between containers

and reports the run's env steps/s (steps per epoch over the median epoch time, the first
epoch left out) and each compose way's ratio to `strata up` at the same N. The image is
built offline from target/release (`deploy/build-images --mode offline`) unless it exists.
Needs a release build (`cargo build --release -p strata`) and a Docker engine with Compose.
"""

import argparse
import csv
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
STRATA = REPO / "target" / "release" / "strata"
COMPOSE_FILE = REPO / "deploy" / "docker-compose.yml"
TOKEN = "bench-token"


def sh(*args, check=True, **kw):
    out = subprocess.run(args, capture_output=True, text=True, **kw)
    if check and out.returncode != 0:
        sys.exit(f"{' '.join(map(str, args))}: {out.stderr.strip() or out.stdout.strip()}")
    return out


def compose_command():
    if sh("docker", "compose", "version", check=False).returncode == 0:
        return ["docker", "compose"]
    return ["docker-compose"]


def strata_run(url, *args):
    env = dict(os.environ, STRATA_TOKEN=TOKEN)
    out = sh(str(STRATA), "run", "--coordinator", url, "--json", *args, env=env, cwd=REPO)
    return json.loads(out.stdout)


def wait_healthy(url, limit=60):
    env = dict(os.environ, STRATA_TOKEN=TOKEN)
    start = time.time()
    while sh(str(STRATA), "health", "--coordinator", url, check=False, env=env).returncode:
        if time.time() - start > limit:
            sys.exit(f"no healthy coordinator at {url}")
        time.sleep(0.5)


def steps_per_s(metrics_csv):
    """Env steps per second of wall time over the epochs after the first."""
    rows = list(csv.DictReader(open(metrics_csv)))
    if len(rows) < 2:
        sys.exit(f"{metrics_csv}: fewer than 2 epochs")
    steps = int(rows[1]["env_steps"]) - int(rows[0]["env_steps"])
    return steps / statistics.median(float(r["time_epoch_s"]) for r in rows[1:])


def one_run(url, actors, epochs, fetch_metrics):
    run = strata_run(
        url, "start", "configs/nav2d.toml", "--actors", str(actors),
        "--set", f"train.epochs={epochs}", "--set", f"eval.every={epochs}",
        "--name", f"bench-{actors}",
    )
    rid = str(run["id"])
    start = time.time()
    while True:
        run = strata_run(url, "status", rid)
        if run["state"] not in ("PENDING", "RUNNING"):
            break
        if time.time() - start > 600:
            sys.exit(f"run {rid} still {run['state']} after 600 s")
        time.sleep(0.5)
    if run["state"] != "SUCCEEDED":
        sys.exit(f"run {rid}: {run['state']}: {run.get('reason')}")
    return steps_per_s(fetch_metrics(run["out_dir"]))


def bench_up(actors, epochs):
    with tempfile.TemporaryDirectory() as data:
        env = dict(os.environ, STRATA_TOKEN=TOKEN)
        up = subprocess.Popen(
            [str(STRATA), "up", "--listen", "127.0.0.1:0", "--data-dir", data],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
        )
        try:
            line = up.stdout.readline()
            url = "http://" + line.split("listening on ")[1].split()[0]
            wait_healthy(url)
            return one_run(url, actors, epochs,
                           lambda out: pathlib.Path(data) / out / "metrics.csv")
        finally:
            up.terminate()
            up.wait(timeout=60)


def bench_compose(compose, image, actors, epochs, remote):
    project = f"stratabench{os.getpid()}"
    port = "50451"
    env = dict(os.environ, STRATA_IMAGE=image, STRATA_PORT=port, STRATA_TOKEN=TOKEN)
    base = compose + ["-p", project, "-f", str(COMPOSE_FILE), "--profile", "remote"]
    scale = ["--scale", "learner=1"]
    scale += (["--scale", "actor=0", "--scale", f"remote-actor={actors}"] if remote
              else ["--scale", f"actor={actors}", "--scale", "remote-actor=0"])
    sh(*base, "up", "-d", *scale, env=env)
    try:
        url = f"http://127.0.0.1:{port}"
        wait_healthy(url)
        container = sh(*base, "ps", "-q", "coordinator", env=env).stdout.strip()

        def fetch(out_dir):
            tmp = pathlib.Path(tempfile.mkdtemp())
            sh("docker", "cp", f"{container}:/data/{out_dir}/metrics.csv", str(tmp))
            return tmp / "metrics.csv"

        return one_run(url, actors, epochs, fetch)
    finally:
        sh(*base, "down", "-v", "--timeout", "30", env=env, check=False)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--actors", default="1,2,4")
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument("--image", default="strata:bench")
    args = p.parse_args()
    if not STRATA.exists():
        sys.exit(f"{STRATA} is missing: cargo build --release -p strata")
    if sh("docker", "image", "inspect", args.image, check=False).returncode != 0:
        sh(str(REPO / "deploy" / "build-images"), "--mode", "offline",
           "--bin-dir", str(STRATA.parent), "--tag", args.image)
    compose = compose_command()
    results = []
    for n in [int(a) for a in args.actors.split(",")]:
        up = bench_up(n, args.epochs)
        shm = bench_compose(compose, args.image, n, args.epochs, remote=False)
        grpc = bench_compose(compose, args.image, n, args.epochs, remote=True)
        results.append({
            "actors": n,
            "env_steps_per_s": {"up": up, "compose_shm": shm, "compose_grpc": grpc},
            "ratio_to_up": {"compose_shm": shm / up, "compose_grpc": grpc / up},
        })
        print(json.dumps(results[-1]), file=sys.stderr)
    print(json.dumps({
        "benchmark": "compose_cluster",
        "config": "configs/nav2d.toml",
        "epochs": args.epochs,
        "note": "env steps per second over the median epoch after the first; one machine",
        "results": results,
    }, indent=2))


if __name__ == "__main__":
    main()
