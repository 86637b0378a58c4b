#!/usr/bin/env python3
"""Makes the seed corpus fuzz/target/seeds/<target>/ from small slices of the test fixtures
(which are never copied into the repository) and from the project's example configurations.

Usage: python3 fuzz/seeds.py [FIXTURES_DIR]   (default: $PANOPTES_FIXTURES or ../shared/fixtures)
Output: $FUZZ_SEEDS_DIR (default fuzz/target/seeds).

Every seed is at most a few KiB cut from the start of a fixture (see README.md for the
licence of the faery test data); DAT and EVT 2.1 seeds are the first EVT 2.0 events re-encoded.
"""
import os
import re
import shutil
import struct
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
fixtures = sys.argv[1] if len(sys.argv) > 1 else os.environ.get(
    "PANOPTES_FIXTURES", os.path.join(ROOT, "..", "shared", "fixtures"))
EV = os.path.join(fixtures, "events")
CORPUS = os.environ.get("FUZZ_SEEDS_DIR", os.path.join(HERE, "target", "seeds"))
SLICE = 2048


def head(name, n):
    with open(os.path.join(EV, name), "rb") as f:
        return f.read(n)


def raw_body(name):
    """The header length of a RAW file (the `%` lines)."""
    d = head(name, 1 << 16)
    pos = 0
    while d.startswith(b"%", pos):
        pos = d.index(b"\n", pos) + 1
    return d, pos


def put(target, name, data):
    os.makedirs(os.path.join(CORPUS, target), exist_ok=True)
    with open(os.path.join(CORPUS, target, name), "wb") as f:
        f.write(data)


for t in ["evt3_decoder", "evt2_decoder", "evt21_decoder", "raw_file", "aedat4", "dat", "csv",
          "npy", "config_toml"]:
    shutil.rmtree(os.path.join(CORPUS, t), ignore_errors=True)

# RAW: the first 2 KiB of each file (header included) and of its words.
for fmt, target, word in [("evt3", "evt3_decoder", 2), ("evt2", "evt2_decoder", 4)]:
    name = f"moving_edges_{fmt}.raw"
    d, hl = raw_body(name)
    put("raw_file", f"moving_edges_{fmt}_head.raw", d[:SLICE])
    body = d[hl:hl + SLICE]
    put(target, f"moving_edges_{fmt}_words.bin", body[:len(body) - len(body) % word])

# EVT 2.0 words decoded (first 2 KiB), re-encoded as EVT 2.1 words, a RAW 2.1 file and DAT.
d, hl = raw_body("moving_edges_evt2.raw")
words = struct.unpack(f"<{SLICE // 4}I", d[hl:hl + SLICE])
evt21 = bytearray()
events = []
th = 0
for w in words:
    ty = w >> 28
    if ty == 0x8:
        th = w & ((1 << 28) - 1)
        evt21 += struct.pack("<Q", (0x8 << 60) | (th << 32))
    elif ty in (0, 1):
        ts, x, y = (w >> 22) & 0x3F, (w >> 11) & 0x7FF, w & 0x7FF
        evt21 += struct.pack("<Q", (ty << 60) | (ts << 54) | (x << 43) | (y << 32) | 1)
        events.append(((th << 6) + ts, x, y, ty))
evt21 = bytes(evt21[:SLICE])
put("evt21_decoder", "moving_edges_evt21_words.bin", evt21)
header21 = b"% evt 2.1\n% format EVT21;width=1280;height=720\n% geometry 1280x720\n"
put("raw_file", "moving_edges_evt21_head.raw", header21 + evt21)
dat = b"% Data file containing CD events.\n% Version 2\n% Width 1280\n% Height 720\n% end\n"
dat += bytes([12, 8])
for t, x, y, p in events[:250]:
    dat += struct.pack("<II", t, x | (y << 14) | (p << 28))
put("dat", "moving_edges_cd.dat", dat)

# AEDAT4: the IOHeader and the first whole packets only (so the seed ends cleanly).
def aedat_head(name, packets, limit):
    d = head(name, 1 << 18)
    end = 18 + struct.unpack("<I", d[14:18])[0]
    for _ in range(packets):
        if end + 8 > len(d):
            break
        size = struct.unpack("<i", d[end + 4:end + 8])[0]
        if end + 8 + size > limit:
            break
        end += 8 + size
    return d[:end]

put("aedat4", "davis346_head.aedat4", aedat_head("davis346.aedat4", 2, 8192))
put("aedat4", "moving_edges_dv_head.aedat4", aedat_head("moving_edges_dv.aedat4", 1, 8192))
put("aedat4", "test_data_gray16.aedat4", head("test_data_gray16.aedat4", SLICE))  # 498 bytes

# CSV: the first 2 KiB, cut at a line end.
d = head("dvs.csv", SLICE)
put("csv", "dvs_head.csv", d[:d.rindex(b"\n") + 1])

# npy: the header with its shape rewritten to the records kept, then whole records.
d = head("davis346_events.npy", 1 << 12)
hlen = struct.unpack("<H", d[8:10])[0]
header = d[10:10 + hlen].decode("latin1")
sizes = {"1": 1, "2": 2, "4": 4, "8": 8}
itemsize = sum(sizes[s] for s in re.findall(r"'[<>|=][a-z](\d)'", header))
n = (SLICE - 10 - hlen) // itemsize
new = re.sub(r"'shape': \(\d+,\)", f"'shape': ({n},)", header)
new = new[:-1].ljust(hlen - 1) + "\n"
assert len(new) == hlen
put("npy", "davis346_events_head.npy", d[:10] + new.encode("latin1") + d[10 + hlen:10 + hlen + n * itemsize])

# Config: the example files.
os.makedirs(os.path.join(CORPUS, "config_toml"), exist_ok=True)
for f in sorted(os.listdir(os.path.join(ROOT, "config", "examples"))):
    if f.endswith(".toml"):
        shutil.copy(os.path.join(ROOT, "config", "examples", f), os.path.join(CORPUS, "config_toml", f))
