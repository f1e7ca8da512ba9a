#!/usr/bin/env python3
"""Reads a run's recording with the `mcap` package (not this project's reader) and prints what
it holds as JSON: channels and their message counts, schemas checked as JSON Schema (draft
2020-12) with messages validated against them, the run's tracking error and largest true force
recomputed from the ground truth and the planner's reference, the attachments and metadata.

    check_recording.py RUN.mcap [--validate-every N]
"""
import argparse
import json
import math
import sys

from mcap.reader import make_reader
import jsonschema


def joint_error(q, qd, elbow, elbow_d):
    """|Delta q|: the vector part of Q^-1 Q_d and the elbow's difference (eq. 13)."""
    w, x, y, z = q
    wd, xd, yd, zd = qd
    e = (x, y, z)
    ed = (xd, yd, zd)
    cross = (ed[1] * e[2] - ed[2] * e[1], ed[2] * e[0] - ed[0] * e[2], ed[0] * e[1] - ed[1] * e[0])
    v = [w * ed[i] - wd * e[i] + cross[i] for i in range(3)]
    d = elbow_d - elbow
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2] + d * d)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("recording")
    p.add_argument("--validate-every", type=int, default=25)
    a = p.parse_args()
    out = {"channels": {}, "schema_errors": [], "validated": 0, "invalid": []}
    with open(a.recording, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        out["profile"] = header.profile
        summary = reader.get_summary()
        validators = {}
        for cid, ch in summary.channels.items():
            schema = summary.schemas[ch.schema_id]
            entry = {
                "count": summary.statistics.channel_message_counts.get(cid, 0),
                "message_encoding": ch.message_encoding,
                "schema": schema.name,
                "schema_encoding": schema.encoding,
            }
            out["channels"][ch.topic] = entry
            try:
                s = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(s)
                validators[cid] = jsonschema.Draft202012Validator(s)
            except Exception as e:  # a schema that is no JSON Schema is the finding
                out["schema_errors"].append(f"{ch.topic}: {e}")
        seen = {}
        truth = {}
        reference = {}
        last_log = {}
        out["log_time_decreasing"] = 0
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            n = seen.get(channel.id, 0)
            seen[channel.id] = n + 1
            data = json.loads(message.data)
            if channel.id in validators and n % a.validate_every == 0:
                err = next(validators[channel.id].iter_errors(data), None)
                if err is not None:
                    out["invalid"].append(f"{channel.topic} #{n}: {err.message}")
                out["validated"] += 1
            if channel.topic == "/truth":
                truth[data["cycle"]] = data
            elif channel.topic == "/reference":
                reference[data["cycle"]] = data
            if channel.topic in ("/truth", "/reference", "/muscle_sensors"):
                # the log time is the cycle's time
                if message.log_time < last_log.get(channel.id, 0):
                    out["log_time_decreasing"] += 1
                last_log[channel.id] = message.log_time
        for cid, n in seen.items():
            topic = summary.channels[cid].topic
            out["channels"][topic]["read"] = n
        errors = []
        max_force = 0.0
        for k in sorted(truth):
            t = truth[k]
            m = t["muscle_count"]
            for v in t["force_n"][:m]:
                if isinstance(v, (int, float)):
                    max_force = max(max_force, v)
            r = reference.get(k)
            if r is None:
                continue
            errors.append(joint_error(t["shoulder_wxyz"], r["shoulder_wxyz"], t["elbow_rad"], r["elbow_rad"]))
        out["truth_cycles"] = len(truth)
        out["scored_cycles"] = len(errors)
        total = 0.0
        for e in errors:
            total += e
        out["mean_error_rad"] = total / max(len(errors), 1)
        out["max_error_rad"] = max(errors) if errors else None
        out["max_force_n"] = max_force
        out["attachments"] = sorted(a.name for a in reader.iter_attachments())
        out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    json.dump(out, sys.stdout, indent=1)


if __name__ == "__main__":
    main()
