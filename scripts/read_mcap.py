"""Reads a selfcal MCAP export with the mcap package and decodes its protobuf messages from the
schemas the file carries (mcap-protobuf-support): a reader that shares no code with selfcal.

    python3 -m pip install -r scripts/requirements.txt
    python3 scripts/read_mcap.py CAMPAIGN.mcap [--all]

Prints the metadata, the channels, the first message of each and the counts, as JSON; with
--all every message is decoded (the default stops after the first 1000 of each channel).
"""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path, decode_all):
    counts, first, log_times = {}, {}, []
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        channels = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            topic = channel.topic
            counts[topic] = counts.get(topic, 0) + 1
            if topic not in first:
                first[topic] = {
                    field.name: (list(value) if hasattr(value, "__len__") and not isinstance(value, str) else value)
                    for field, value in decoded.ListFields()
                }
            log_times.append(message.log_time) if len(log_times) < 1 else None
            if not decode_all and all(n >= 1000 for n in counts.values()) and len(counts) == len(channels):
                break
        stats = summary.statistics
    print(json.dumps({
        "metadata_keys": {name: sorted(fields) for name, fields in metadata.items()},
        "created": metadata.get("selfcal", {}).get("created"),
        "channels": channels,
        "message_count": {summary.channels[k].topic: v for k, v in stats.channel_message_counts.items()},
        "decoded": counts,
        "first": first,
        "first_log_time_ns": log_times[0] if log_times else None,
        "start_time_ns": stats.message_start_time,
    }, indent=1, default=str))


if __name__ == "__main__":
    main(sys.argv[1], "--all" in sys.argv[2:])
