#!/usr/bin/env bash
# Regenerates the committed fuzz corpus fuzz/corpus/<target>/ from synthetic events (no
# fixture data), written by panoptes' own writers through the CLI:
#
#   cargo build -p panoptes-cli && bash fuzz/make_corpus.sh [path/to/panoptes]
#
# The events: a few hundred from a deterministic generator, with runs of neighbouring pixels
# on one row (EVT 3.0 vector words), both polarities, and a time jump past 2^24 us (EVT 3.0
# time-high wrap) - small inputs that reach deep into every decoder.
set -euo pipefail
cd "$(dirname "$0")"
PANOPTES="${1:-../target/debug/panoptes}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 - "$work/ev.csv" <<'PY'
import sys
rows, t, s = [], 0, 12345
for i in range(600):
    s = (s * 1103515245 + 12345) % 2**31
    t += 1 + s % 40
    if i == 400:
        t += 16_777_216  # past the EVT 3.0 24-bit time wrap
    if i % 50 < 12:      # a run along one row: vectorised words
        x, y = 100 + i % 50, 77
    else:
        x, y = s % 640, (s >> 10) % 480
    rows.append(f"{t},{x},{y},{(s >> 20) & 1}")
open(sys.argv[1], "w").write("\n".join(rows) + "\n")
PY
conv() { "$PANOPTES" events convert "$work/ev.csv" "$1" --width 640 --height 480 "${@:2}" >/dev/null; }
conv "$work/ev3.raw" --format evt3
conv "$work/ev2.raw" --format evt2
conv "$work/ev21.raw" --format evt21
conv "$work/ev.aedat4"
conv "$work/ev.dat"
conv "$work/ev.npy"
body() { python3 -c 'import sys; d=open(sys.argv[1],"rb").read(); p=0
while d.startswith(b"%",p): p=d.index(b"\n",p)+1
sys.stdout.buffer.write(d[p:])' "$1"; }
rm -rf corpus
mkdir -p corpus/{evt3_decoder,evt2_decoder,evt21_decoder,raw_file,aedat4,dat,csv,npy,config_toml,lz4_block}
body "$work/ev3.raw" > corpus/evt3_decoder/synthetic_evt3_words.bin
body "$work/ev2.raw" > corpus/evt2_decoder/synthetic_evt2_words.bin
body "$work/ev21.raw" > corpus/evt21_decoder/synthetic_evt21_words.bin
cp "$work/ev3.raw" corpus/raw_file/synthetic_evt3.raw
cp "$work/ev2.raw" corpus/raw_file/synthetic_evt2.raw
cp "$work/ev21.raw" corpus/raw_file/synthetic_evt21.raw
cp "$work/ev.aedat4" corpus/aedat4/synthetic.aedat4
cp "$work/ev.dat" corpus/dat/synthetic.dat
head -c 4096 "$work/ev.csv" > corpus/csv/synthetic.csv
cp "$work/ev.npy" corpus/npy/synthetic.npy
cp ../config/examples/*.toml corpus/config_toml/
# lz4_block: the first events packet's LZ4 frame, and its first block after one input byte.
python3 - "$work/ev.aedat4" <<'PY'
import struct, sys
f = open(sys.argv[1], "rb").read()
p = 18 + struct.unpack_from("<I", f, 14)[0]
size = struct.unpack_from("<i", f, p + 4)[0]
frame = f[p + 8 : p + 8 + size]
open("corpus/lz4_block/frame", "wb").write(frame)
q = 7 + (8 if frame[4] & 8 else 0)
word = struct.unpack_from("<I", frame, q)[0]
open("corpus/lz4_block/block", "wb").write(b"\x00" + frame[q + 4 : q + 4 + (word & 0x7FFFFFFF)])
PY
du -sh corpus
