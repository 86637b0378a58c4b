#!/usr/bin/env python3
"""Reads MCAP files written by `panoptes record ... OUT.mcap` with independent readers.

Usage:
  check_mcap.py topics FILE
      Every message, decoded twice: by the `mcap` reader with `mcap-ros2-support`'s CDR decoder
      (indexed reading through the summary), and by `rosbags` (its own MCAP reader and CDR
      deserialiser, types registered from the file's ros2msg schemas). One JSON line per topic:
      {"topic", "schema", "mcap": {"count", ...checks}, "rosbags": {"count", ...}}, where the
      checks are per type (Image: every message's width, height, encoding, step and data
      length; EventPacket: encodings, sizes, seq strictly increasing; CameraInfo: model and
      matrices; CompressedVideo: formats).
  check_mcap.py events FILE TOPIC WIDTH HEIGHT
      The topic's EventPacket payloads concatenated (in log-time order) into an EVT 3.0 RAW
      file, read by faery; prints {"status", "summary": {count, t_first, ...}}.
  check_mcap.py h264 FILE TOPIC
      Each CompressedVideo message fed to PyAV's H.264 decoder (FFmpeg), from the first
      keyframe on; prints {"messages", "skipped_before_keyframe", "keyframes", "decoded",
      "sizes": {"WxH": n}, "per_message_ok"}.
  check_mcap.py stream FILE
      Non-summary streaming read (mcap's StreamReader, as for a file cut short): the messages
      of every complete chunk, then the error that ends the read; prints {"messages",
      "by_topic", "end"}.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _image_check(acc: dict, m) -> None:
    acc.setdefault("sizes", defaultdict(int))[f"{m.width}x{m.height}"] += 1
    acc.setdefault("encodings", set()).add(m.encoding)
    data_len = len(m.data)
    if data_len != m.step * m.height:
        acc["bad_length"] = acc.get("bad_length", 0) + 1


def _event_packet_check(acc: dict, m) -> None:
    acc.setdefault("encodings", set()).add(m.encoding)
    acc.setdefault("sizes", defaultdict(int))[f"{m.width}x{m.height}"] += 1
    last = acc.get("last_seq")
    if last is not None and int(m.seq) <= last:
        acc["seq_not_increasing"] = acc.get("seq_not_increasing", 0) + 1
    acc["last_seq"] = int(m.seq)
    acc["bytes"] = acc.get("bytes", 0) + len(m.events)


def _camera_info_check(acc: dict, m) -> None:
    acc.setdefault("models", set()).add(m.distortion_model)
    acc["k"] = [float(v) for v in m.k]
    acc["d"] = [float(v) for v in m.d]
    acc["p"] = [float(v) for v in m.p]
    acc["size"] = [int(m.width), int(m.height)]


def _video_check(acc: dict, m) -> None:
    acc.setdefault("formats", set()).add(m.format)


def _imu_check(acc: dict, m) -> None:
    acc["last_accel_z"] = float(m.linear_acceleration.z)


CHECKS = {
    "sensor_msgs/msg/Image": _image_check,
    "event_camera_msgs/msg/EventPacket": _event_packet_check,
    "sensor_msgs/msg/CameraInfo": _camera_info_check,
    "foxglove_msgs/msg/CompressedVideo": _video_check,
    "sensor_msgs/msg/Imu": _imu_check,
}


def _jsonable(acc: dict) -> dict:
    out = {}
    for k, v in acc.items():
        if isinstance(v, set):
            out[k] = sorted(v)
        elif isinstance(v, defaultdict):
            out[k] = dict(v)
        else:
            out[k] = v
    return out


def read_mcap(path: str) -> tuple[dict, dict]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    per_topic: dict = defaultdict(lambda: {"count": 0})
    schemas: dict = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is None:
            raise RuntimeError("no summary section")
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            acc = per_topic[channel.topic]
            acc["count"] += 1
            schemas[channel.topic] = schema.name
            check = CHECKS.get(schema.name)
            if check:
                check(acc, decoded)
        stats = summary.statistics
        acc_chunks = len(summary.chunk_indexes)
    info = {
        "chunks": acc_chunks,
        "message_count": stats.message_count if stats else None,
    }
    return {t: _jsonable(a) for t, a in per_topic.items()}, {"schemas": schemas, **info}


def read_rosbags(path: str) -> dict:
    from rosbags.highlevel import AnyReader

    per_topic: dict = defaultdict(lambda: {"count": 0})
    with AnyReader([Path(path)]) as reader:
        for connection, _timestamp, rawdata in reader.messages():
            msg = reader.deserialize(rawdata, connection.msgtype)
            acc = per_topic[connection.topic]
            acc["count"] += 1
            check = CHECKS.get(connection.msgtype)
            if check:
                check(acc, msg)
    return {t: _jsonable(a) for t, a in per_topic.items()}


def cmd_topics(path: str) -> int:
    mcap_topics, info = read_mcap(path)
    try:
        ros_topics = read_rosbags(path)
        ros_error = None
    except Exception as e:  # reported, and the Rust test fails on it
        import traceback

        ros_topics, ros_error = {}, "".join(traceback.format_exception_only(type(e), e)).strip()
    for topic in sorted(set(mcap_topics) | set(ros_topics)):
        print(
            json.dumps(
                {
                    "topic": topic,
                    "schema": info["schemas"].get(topic),
                    "mcap": mcap_topics.get(topic),
                    "rosbags": ros_topics.get(topic),
                    "rosbags_error": ros_error,
                }
            )
        )
    print(json.dumps({"file": path, **{k: v for k, v in info.items() if k != "schemas"}}))
    return 0


def cmd_events(path: str, topic: str, width: int, height: int) -> int:
    from mcap.reader import make_reader

    from check_files import faery_summary

    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    words = bytearray()
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[factory])
        for _schema, _channel, _message, decoded in reader.iter_decoded_messages(
            topics=[topic], log_time_order=True
        ):
            if decoded.encoding != "evt3":
                raise RuntimeError(f"encoding {decoded.encoding}")
            words += bytes(decoded.events)
    with tempfile.TemporaryDirectory() as tmp:
        raw = os.path.join(tmp, "events.raw")
        with open(raw, "wb") as out:
            out.write(b"% evt 3.0\n")
            out.write(f"% format EVT3;height={height};width={width}\n".encode())
            out.write(f"% geometry {width}x{height}\n".encode())
            out.write(b"% end\n")
            out.write(bytes(words))
        summary = faery_summary({"path": raw, "kind": "evt3", "width": width, "height": height})
    print(json.dumps({"status": "ok", "bytes": len(words), "summary": summary}))
    return 0


def cmd_h264(path: str, topic: str) -> int:
    import av
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    codec = av.CodecContext.create("h264", "r")
    messages = skipped = keyframes = decoded = per_message_ok = 0
    sizes: dict = defaultdict(int)
    started = False
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, _c, _m, msg in reader.iter_decoded_messages(topics=[topic], log_time_order=True):
            messages += 1
            data = bytes(msg.data)
            nal_types = _nal_types(data)
            is_key = 5 in nal_types
            keyframes += int(is_key)
            if not started:
                if not (is_key and 7 in nal_types and 8 in nal_types):
                    skipped += 1
                    continue
                started = True
            # One message is one access unit: one packet, no parser needed.
            frames = list(codec.decode(av.Packet(data)))
            for fr in frames:
                sizes[f"{fr.width}x{fr.height}"] += 1
                decoded += 1
            if frames:
                per_message_ok += 1
    try:
        for fr in codec.decode(None):
            sizes[f"{fr.width}x{fr.height}"] += 1
            decoded += 1
    except av.error.EOFError:
        pass
    print(
        json.dumps(
            {
                "messages": messages,
                "skipped_before_keyframe": skipped,
                "keyframes": keyframes,
                "decoded": decoded,
                "sizes": dict(sizes),
                "per_message_ok": per_message_ok,
            }
        )
    )
    return 0


def _nal_types(data: bytes) -> set:
    """The NAL unit types of an Annex B access unit."""
    types = set()
    i = 0
    n = len(data)
    while True:
        j = data.find(b"\x00\x00\x01", i)
        if j < 0 or j + 3 >= n:
            return types
        types.add(data[j + 3] & 0x1F)
        i = j + 3


def cmd_stream(path: str) -> int:
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    messages = 0
    by_topic: dict = defaultdict(int)
    channels: dict = {}
    end = "complete"
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, emit_chunks=False).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    messages += 1
                    by_topic[channels.get(record.channel_id, "?")] += 1
        except Exception as e:  # the cut: reported, the test judges it
            end = f"{type(e).__name__}: {e}"
    print(json.dumps({"messages": messages, "by_topic": dict(by_topic), "end": end}))
    return 0


def main() -> int:
    if len(sys.argv) < 3:
        print(__doc__, file=sys.stderr)
        return 2
    cmd, path = sys.argv[1], sys.argv[2]
    if cmd == "topics":
        return cmd_topics(path)
    if cmd == "events":
        return cmd_events(path, sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
    if cmd == "h264":
        return cmd_h264(path, sys.argv[3])
    if cmd == "stream":
        return cmd_stream(path)
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
