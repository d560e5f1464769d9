"""Writes the seed corpus of every fuzz target (scripts/fuzz.sh calls it).

usage: pack.py CORPUS_ROOT CHECKPOINT_DIR

config: each shipped config, alone and with overrides (NUL-separated); maze_layout: the
built-in layouts; batch: a valid batch of 2 transitions in both carriers; checkpoint: a real
checkpoint of fuzz/seeds/tiny.toml, with true checksums and with its own checksums file.
"""

import pathlib
import struct
import sys

root, checkpoint = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
repo = pathlib.Path(__file__).resolve().parents[2]


def write(target, name, data):
    d = root / target
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data)


for cfg in sorted((repo / "configs").glob("*.toml")):
    text = cfg.read_bytes()
    write("config", cfg.stem, text)
    write("config", cfg.stem + "-set", text + b"\0train.epochs=3\0sac.hidden=[8, 8]\0seed=7")
for layout in sorted((repo / "core" / "layouts").glob("*.txt")):
    write("maze_layout", layout.stem, layout.read_bytes())

# Two transitions of obs, skill, action, disc width 2: obs | skill | action | next_obs |
# disc_next | done | steps_left.
count, dims = 2, (2, 2, 2, 2)
payload = [0.1] * (count * 10) + [0.0, 1.0] + [2.0, 1.0]
floats = struct.pack(f"<{len(payload)}f", *payload)
header = struct.pack("<QIIQQQIIIII", 1, 1, 0, 7, 3, 5, count, *dims)
write("batch", "shm-own-header", b"\x01" + header + floats)
write("batch", "shm-learner", b"\x03" + header + floats)


def varint(n):
    out = b""
    while True:
        byte, n = n & 0x7F, n >> 7
        out += bytes([byte | (0x80 if n else 0)])
        if not n:
            return out


fields = [(1, 1), (2, 1), (4, 7), (5, 3), (6, 5), (7, count), (8, 2), (9, 2), (10, 2), (12, 2)]
block = b"".join(varint(tag << 3) + varint(v) for tag, v in fields)
block += varint(11 << 3 | 2) + varint(len(floats)) + floats
write("batch", "grpc-own-header", b"\x00" + block)
write("batch", "grpc-learner", b"\x02" + block)

tensors = (checkpoint / "tensors.safetensors").read_bytes()
state = (checkpoint / "state.json").read_bytes()
files = struct.pack("<I", len(tensors)) + tensors + struct.pack("<I", len(state)) + state
write("checkpoint", "true-checksums", b"\x01" + files)
write("checkpoint", "own-checksums", b"\x00" + files + (checkpoint / "checksums.json").read_bytes())
