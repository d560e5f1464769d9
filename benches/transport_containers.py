#!/usr/bin/env python3
"""Transitions per second between containers: shared memory against gRPC, in one run on one
machine. Prints JSON.

usage: benches/transport_containers.py [--publishers 1,2,4] [--image strata:bench]

For every publisher count N, one learner container (`strata bench transport --end learner`)
takes the batches of N publisher containers (`--end publishers`, one actor sink each), both
ways the run processes do it:

  shm    the containers share /dev/shm and iceoryx2's root through two tmpfs volumes, as
         deploy/docker-compose.yml's learner and actor services do
  grpc   they share nothing but a network; every publisher streams to the learner
         (`strata.v1.Transitions/Stream`), as the `remote-actor` service does

The learner validates, sequence-checks and decodes every batch (1024 transitions, 32-d
state) and times from the first batch's arrival to the last one's. The image is built
offline from target/release (`deploy/build-images --mode offline`) unless it exists.
"""

import argparse
import json
import os
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
BATCHES = {"shm": 2000, "grpc": 400}


def sh(*args, check=True):
    out = subprocess.run(args, capture_output=True, text=True)
    if check and out.returncode != 0:
        sys.exit(f"{' '.join(args)}: {out.stderr.strip() or out.stdout.strip()}")
    return out.stdout.strip()


def tmpfs_volume(name, size):
    sh("docker", "volume", "create", "--driver", "local", "--opt", "type=tmpfs",
       "--opt", "device=tmpfs", "--opt", f"o=size={size},uid=10001,gid=10001,mode=0700", name)


def measure(image, carrier, n, tag):
    net, shm, iox = f"{tag}-net", f"{tag}-shm", f"{tag}-iox"
    learner = f"{tag}-learner"
    sh("docker", "network", "create", net)
    mounts = []
    if carrier == "shm":
        tmpfs_volume(shm, "512m")
        tmpfs_volume(iox, "16m")
        mounts = ["-v", f"{shm}:/dev/shm", "-v", f"{iox}:/tmp/iceoryx2"]
    common = ["--carrier", carrier, "--run", "7", "--slots", str(n)]
    try:
        sh("docker", "run", "-d", "--name", learner, "--network", net, *mounts, image,
           "bench", "transport", "--end", "learner", "--publishers", str(n),
           "--batches", str(BATCHES[carrier]), "--grpc-batches", str(BATCHES[carrier]),
           "--listen", "0.0.0.0:50060", *common)
        publishers = []
        for k in range(n):
            name = f"{tag}-publisher-{k}"
            per = str(BATCHES[carrier] // n)
            sh("docker", "run", "-d", "--name", name, "--network", net, *mounts, image,
               "bench", "transport", "--end", "publishers", "--publishers", "1",
               "--batches", per, "--grpc-batches", per, "--first-actor", str(k),
               "--learner-url", f"http://{learner}:50060", *common)
            publishers.append(name)
        code = sh("docker", "wait", learner)
        logs = subprocess.run(["docker", "logs", learner], capture_output=True, text=True)
        if code != "0":
            sys.exit(f"{carrier} x{n}: the learner exited {code}: {logs.stderr[-2000:]}")
        for p in publishers:
            if sh("docker", "wait", p) != "0":
                sys.exit(f"{carrier} x{n}: publisher {p} failed: {sh('docker', 'logs', p)}")
        return json.loads(logs.stdout.strip().splitlines()[-1])["result"]
    finally:
        names = sh("docker", "ps", "-aq", "--filter", f"name={tag}-", check=False).split()
        if names:
            sh("docker", "rm", "-f", *names, check=False)
        sh("docker", "network", "rm", net, check=False)
        if carrier == "shm":
            sh("docker", "volume", "rm", "-f", shm, iox, check=False)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--publishers", default="1,2,4")
    p.add_argument("--image", default="strata:bench")
    args = p.parse_args()
    missing = subprocess.run(["docker", "image", "inspect", args.image], capture_output=True)
    if missing.returncode != 0:
        release = REPO / "target" / "release"
        if not (release / "strata").exists():
            sys.exit("target/release/strata is missing: cargo build --release -p strata")
        sh(str(REPO / "deploy" / "build-images"), "--mode", "offline",
           "--bin-dir", str(release), "--tag", args.image)
    results = []
    for n in [int(x) for x in args.publishers.split(",")]:
        row = {"publishers": n}
        for carrier in ("shm", "grpc"):
            r = measure(args.image, carrier, n, f"stratabench{os.getpid()}-{carrier}{n}")
            row[carrier] = {"transitions_per_s": r["transitions_per_s"], "gb_per_s": r["gb_per_s"]}
        row["shm_over_grpc"] = row["shm"]["transitions_per_s"] / row["grpc"]["transitions_per_s"]
        print(json.dumps(row), file=sys.stderr)
        results.append(row)
    print(json.dumps({
        "benchmark": "transport_containers",
        "batch": 1024,
        "note": "one learner container, N publisher containers; shm: shared tmpfs /dev/shm and iceoryx2 root; grpc: a docker network",
        "results": results,
    }, indent=2))


if __name__ == "__main__":
    main()
