"""A rosbag2 folder (MCAP storage, ``metadata.yaml`` version 9) written without ROS.

Messages are serialised to CDR by ``rosbags``' type store (ROS 2 Jazzy's definitions); the
MCAP file is :class:`~bulletform.ros.mcap_file.McapFile`, readable after every :meth:`flush`.
``metadata.yaml`` (in JSON, which YAML readers take) is written atomically when the bag opens,
every :data:`METADATA_EVERY` flushes and at close: after a kill its message counts may lag the
MCAP file's by that many flushes (readers take the messages from the MCAP file).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

from bulletform.ros.mcap_file import McapFile

BAG_VERSION = 9  # rosbag2's metadata version (ROS 2 Jazzy)
METADATA_EVERY = 20  # flushes between rewrites of metadata.yaml (1 s of a recording at 20 Hz)


def typestore():
    """ROS 2 Jazzy's message types, from ``rosbags`` (the ``ros`` extra)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "recording and replaying rosbags needs the ros extra: pip install 'bulletform[ros]'"
        ) from exc
    return get_typestore(Stores.ROS2_JAZZY)


def _ns(ns: int) -> dict:
    return {"nanoseconds": int(ns)}


class BagWriter:
    """Write topics to a new rosbag2 folder ``folder`` (an error if it exists, unless
    ``overwrite``); ``write`` in time order, ``flush`` to make what was written durable."""

    def __init__(self, folder: str | Path, overwrite: bool = False, store=None):
        self.folder = Path(folder)
        if self.folder.exists():
            if not overwrite:
                raise FileExistsError(f"{self.folder} exists (pass overwrite=True to replace it)")
            shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True)
        self.store = store if store is not None else typestore()
        self.file_name = f"{self.folder.name}_0.mcap"
        self.mcap = McapFile(self.folder / self.file_name)
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, tuple[int, str, str]] = {}  # topic -> (channel id, type, hash)
        self._flushes = 0
        self._write_metadata()

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Declare ``topic`` with ROS type ``msgtype`` (e.g. ``std_msgs/msg/Float64``)."""
        if topic in self._topics:
            raise ValueError(f"topic {topic} added twice")
        if msgtype not in self._schemas:
            msgdef, _ = self.store.generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self.mcap.add_schema(msgtype, "ros2msg", msgdef)
        cid = self.mcap.add_channel(
            topic, self._schemas[msgtype], "cdr", {"offered_qos_profiles": ""}
        )
        self._topics[topic] = (cid, msgtype, self.store.hash_rihs01(msgtype))

    @property
    def topics(self) -> dict[str, str]:
        """Each declared topic's ROS type."""
        return {t: v[1] for t, v in self._topics.items()}

    def write(self, topic: str, time_ns: int, msg) -> None:
        """Serialise ``msg`` (a type-store message object of the topic's type) at ``time_ns``."""
        if topic not in self._topics:
            raise KeyError(f"topic {topic} was not added")
        cid, msgtype, _ = self._topics[topic]
        self.mcap.write(cid, time_ns, self.store.serialize_cdr(msg, msgtype))

    def flush(self) -> None:
        """Write what is pending to the MCAP file (readable from then on)."""
        self.mcap.flush()
        if self._flushes % METADATA_EVERY == 0:  # the first flush lists every topic added
            self._write_metadata()
        self._flushes += 1

    def close(self) -> None:
        self.mcap.close()
        self._write_metadata()

    def _write_metadata(self) -> None:
        counts = self.mcap.counts()
        start = self.mcap.start_ns or 0
        duration = self.mcap.end_ns - start if self.mcap.message_count else 0
        total = self.mcap.message_count
        info = {
            "version": BAG_VERSION,
            "storage_identifier": "mcap",
            "relative_file_paths": [self.file_name],
            "duration": _ns(duration),
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic,
                        "type": msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": [],
                        "type_description_hash": digest,
                    },
                    "message_count": counts[cid],
                }
                for topic, (cid, msgtype, digest) in self._topics.items()
            ],
            "compression_format": "",
            "compression_mode": "",
            "files": [
                {
                    "path": self.file_name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": _ns(duration),
                    "message_count": total,
                }
            ],
            "custom_data": {"writer": "bulletform"},
            "ros_distro": "jazzy",
        }
        tmp = self.folder / "metadata.yaml.tmp"
        tmp.write_text(json.dumps({"rosbag2_bagfile_information": info}, indent=1))
        os.replace(tmp, self.folder / "metadata.yaml")
