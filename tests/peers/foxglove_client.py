"""A Foxglove WebSocket protocol client (foxglove.websocket.v1) independent of panoptes.

Usage: foxglove_client.py WS_URL FRAMES_TOPIC EVENTS_TOPIC DUMP_PATH

Connects with the `websockets` package, checks serverInfo, waits for both topics to be
advertised, subscribes to them and decodes the CDR messages with mcap-ros2-support's decoder
built from the advertised `ros2msg` schema text (not from any panoptes code). Prints one JSON
line: the first Image's width, height, encoding and data length, and the EventPacket's
geometry and encoding; the EventPacket `events` payloads (EVT 3.0 words) received are written,
concatenated, to DUMP_PATH for the Rust test to decode.
"""

import json
import struct
import sys
import time

from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.websocket.v1"


def main() -> int:
    url, frames_topic, events_topic, dump_path = sys.argv[1:5]
    factory = DecoderFactory()
    with connect(url, subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10) as ws:
        assert ws.subprotocol == SUBPROTOCOL, ws.subprotocol
        info = json.loads(ws.recv(timeout=10))
        assert info["op"] == "serverInfo", info
        assert isinstance(info["capabilities"], list), info
        channels = {}
        deadline = time.monotonic() + 20
        while not (frames_topic in channels and events_topic in channels):
            assert time.monotonic() < deadline, f"not advertised: {list(channels)}"
            msg = json.loads(ws.recv(timeout=10))
            if msg["op"] != "advertise":
                continue
            for c in msg["channels"]:
                assert c["encoding"] == "cdr", c
                assert c["schemaEncoding"] == "ros2msg", c
                channels[c["topic"]] = c
        decoders = {}
        subs = []
        for sub_id, topic in ((1, frames_topic), (2, events_topic)):
            c = channels[topic]
            schema = Schema(
                id=c["id"],
                name=c["schemaName"],
                encoding=c["schemaEncoding"],
                data=c["schema"].encode(),
            )
            decoders[sub_id] = factory.decoder_for(c["encoding"], schema)
            assert decoders[sub_id] is not None, c
            subs.append({"id": sub_id, "channelId": c["id"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        result = {}
        packets = 0
        with open(dump_path, "wb") as dump:
            while "image" not in result or packets < 20:
                assert time.monotonic() < deadline + 20, result
                m = ws.recv(timeout=10)
                if isinstance(m, str):
                    continue
                opcode, sub_id, log_ns = struct.unpack_from("<BIQ", m, 0)
                assert opcode == 0x01, opcode
                assert abs(log_ns / 1e9 - time.time()) < 60, log_ns
                msg = decoders[sub_id](m[13:])
                if sub_id == 1 and "image" not in result:
                    result["image"] = {
                        "width": msg.width,
                        "height": msg.height,
                        "encoding": msg.encoding,
                        "step": msg.step,
                        "data_len": len(msg.data),
                        "frame_id": msg.header.frame_id,
                    }
                elif sub_id == 2:
                    result["events"] = {
                        "width": msg.width,
                        "height": msg.height,
                        "encoding": msg.encoding,
                        "frame_id": msg.header.frame_id,
                    }
                    dump.write(bytes(msg.events))
                    packets += 1
        result["events"]["packets"] = packets
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
