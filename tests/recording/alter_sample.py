#!/usr/bin/env python3
"""Copies a run's recording with one recorded sample altered, using the `mcap` package (not
this project's writer): the message of CHANNEL whose `cycle` (or KEY: `seq`) is CYCLE gets
VALUE added to the number at FIELD (a path such as `muscles.3.force_n`). Everything else
(schemas, channels, every other message, attachments, metadata) is copied as it is. A replay of
the copy must find the divergence at that message.

    alter_sample.py IN.mcap OUT.mcap CHANNEL CYCLE FIELD VALUE [KEY]
"""
import json
import sys

from mcap.reader import make_reader
from mcap.writer import Writer


def main():
    src, dst, channel, cycle, field, value = sys.argv[1:7]
    key = sys.argv[7] if len(sys.argv) > 7 else "cycle"
    cycle, value = int(cycle), float(value)
    path = field.split(".")
    altered = 0
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        header = reader.get_header()
        w = Writer(out)
        w.start(profile=header.profile, library=header.library)
        schemas, channels = {}, {}
        for schema, ch, msg in reader.iter_messages(log_time_order=False):
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if ch.id not in channels:
                channels[ch.id] = w.register_channel(
                    ch.topic, ch.message_encoding, schemas[schema.id], ch.metadata
                )
            data = msg.data
            if ch.topic == channel:
                m = json.loads(data)
                if m.get(key) == cycle:
                    node = m
                    for p in path[:-1]:
                        node = node[int(p)] if isinstance(node, list) else node[p]
                    # an integer stays one (a count, a time)
                    if isinstance(node[path[-1]], int):
                        node[path[-1]] += int(value)
                    else:
                        node[path[-1]] += value
                    data = json.dumps(m, separators=(",", ":")).encode()
                    altered += 1
            w.add_message(channels[ch.id], msg.log_time, data, msg.publish_time, msg.sequence)
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        w.finish()
    if altered != 1:
        sys.exit(f"{altered} messages of {channel} with {key} {cycle} (expected one)")


if __name__ == "__main__":
    main()
