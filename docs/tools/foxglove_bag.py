"""One MCAP file for Foxglove Studio's remote-file source, which opens one URL.

Writes every channel of ``closed_loop/closed_loop_0.mcap`` (the 3D scene, the poses, the error
plots) and the camera channels of ``images/images_0.mcap`` (``/camera/...``: the images and
their CameraInfo) into one file, messages in log-time order, schemas, channel metadata (QoS)
and stamps unchanged. The images are those of the ground-truth approach (``capturekit
render`` draws the simulate stage's run), the rest is the closed loop's: the two share the
epoch and mission time but are two flights; ``images/``'s own ``/tf`` is left out so that
the 3D scene shows the closed loop only.

    python docs/tools/foxglove_bag.py RUN_DIR OUT.mcap

A documentation command (docs/tools/README.md), not part of capturekit.
"""

from __future__ import annotations

import heapq
import sys
from collections.abc import Iterator
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.writer import Writer

SOURCES = (
    # (file in the run folder, the topics taken from it: None for all)
    ("closed_loop/closed_loop_0.mcap", None),
    ("images/images_0.mcap", "/camera/"),
)

Item = tuple[int, int, Schema | None, Channel, Message]


def _messages(path: Path, order: int, prefix: str | None) -> Iterator[Item]:
    with path.open("rb") as stream:
        reader = make_reader(stream)
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if prefix is None or channel.topic.startswith(prefix):
                yield message.log_time, order, schema, channel, message


def merge(run_dir: Path, out: Path) -> dict[str, int]:
    """Write the merged file; returns the message count per topic."""
    streams = [
        _messages(run_dir / name, order, prefix) for order, (name, prefix) in enumerate(SOURCES)
    ]
    schema_ids: dict[tuple[int, int], int] = {}
    channel_ids: dict[tuple[int, int], int] = {}
    counts: dict[str, int] = {}
    with out.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="capturekit docs/tools/foxglove_bag.py")
        for log_time, order, schema, channel, message in heapq.merge(
            *streams, key=lambda item: (item[0], item[1])
        ):
            key = (order, channel.id)
            if key not in channel_ids:
                schema_id = 0
                if schema is not None:
                    if (order, schema.id) not in schema_ids:
                        schema_ids[order, schema.id] = writer.register_schema(
                            schema.name, schema.encoding, schema.data
                        )
                    schema_id = schema_ids[order, schema.id]
                channel_ids[key] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_id, dict(channel.metadata)
                )
            writer.add_message(
                channel_ids[key], log_time, message.data, message.publish_time, message.sequence
            )
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        writer.finish()
    return counts


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    for topic, count in sorted(merge(Path(sys.argv[1]), Path(sys.argv[2])).items()):
        sys.stdout.write(f"{topic}: {count}\n")
