#!/usr/bin/env python3
"""Reads a run's flight record (run.mcap) with the independent Python `mcap` reader and checks
it against the recorder's own counts (record.json): every channel's message count equals the
recorder's `written`, and every message validates against its channel's JSON schema.

    python3 scripts/check-mcap.py RUN_DIR      (pip install mcap jsonschema)

Exit 0 when everything matches; 1 with the differences otherwise; 2 when the reader is missing.
"""
import json
import sys
from collections import Counter
from pathlib import Path

try:
    import jsonschema
    from mcap.reader import make_reader
except ImportError as e:  # pragma: no cover
    print(f"check-mcap: {e}: pip install mcap jsonschema", file=sys.stderr)
    sys.exit(2)


def main(run_dir: Path) -> int:
    stats = json.loads((run_dir / "record.json").read_text())
    counts = Counter()
    invalid = Counter()
    first_error = {}
    validators = {}
    with open(stats.get("path") or run_dir / "run.mcap", "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            topic = channel.topic
            counts[topic] += 1
            if topic not in validators:
                assert schema.encoding == "jsonschema", schema.encoding
                assert channel.message_encoding == "json", channel.message_encoding
                validators[topic] = jsonschema.Draft202012Validator(json.loads(schema.data))
            try:
                validators[topic].validate(json.loads(message.data))
            except jsonschema.ValidationError as e:
                invalid[topic] += 1
                first_error.setdefault(topic, e.message)
    problems = []
    for topic, c in stats["channels"].items():
        if counts[topic] != c["written"]:
            problems.append(f"{topic}: {counts[topic]} in the file, the recorder wrote {c['written']}")
    for topic in counts:
        if topic not in stats["channels"]:
            problems.append(f"{topic}: in the file, not in record.json")
    for topic, n in invalid.items():
        problems.append(f"{topic}: {n} messages fail the schema, first: {first_error[topic]}")
    for topic in sorted(counts):
        print(f"{topic}: {counts[topic]} messages, {invalid[topic]} invalid")
    if problems:
        print("\n".join(problems), file=sys.stderr)
        return 1
    print(f"ok: {sum(counts.values())} messages on {len(counts)} channels match record.json")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    sys.exit(main(Path(sys.argv[1])))
