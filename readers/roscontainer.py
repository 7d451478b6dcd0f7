"""What a ROS log's container is: format version, storage, compression, and whether it was finalised.

``certgrid info`` shows it (:func:`container_info`); reading never depends on it.

MCAP
    The header's profile and library, the chunks' compressions (from the summary's chunk
    indexes), whether it has a summary (``indexed``) and ends with the closing magic
    (``finalised``: a recording cut off has neither, and is read by streaming).
ROS 1 bag
    Format 2.0; the chunks' compressions (from the chunk records' headers); ``finalised``
    when the bag header points at the index (``index_pos`` not 0: ``rosbag reindex``
    writes it).
ROS 2 bag
    metadata.yaml's ``version``, ``storage_identifier``, ``compression_format`` and
    ``compression_mode``, ``ros_distro``, the storage files; ``finalised`` when every MCAP
    storage file ends with the closing magic (metadata.yaml is written last: a bag folder
    holding it was closed).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from mcap.reader import make_reader

from .mcaplog import _MCAP_ERRORS, MAGIC
from .rosbag import KNOWN_VERSION, ROS1_MAGIC, _bag_folder, bag_metadata, header_fields, storage_files

__all__ = ["container_info"]

#: The chunk records walked at most in a ROS 1 bag (their headers only) to list its compressions.
MAX_RECORDS = 1 << 20
_CHUNK_OP = 5


def _ends_with_magic(path: str) -> bool:
    size = os.path.getsize(path)
    if size < 2 * len(MAGIC):
        return False
    with open(path, "rb") as f:
        f.seek(size - len(MAGIC))
        return f.read(len(MAGIC)) == MAGIC


def _mcap_info(path: str) -> dict:
    """An MCAP file's profile, library, chunk compressions, summary and end."""
    info = {"container": "mcap", "finalised": _ends_with_magic(path)}
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            info.update(profile=header.profile, library=header.library)
            summary = reader.get_summary() if info["finalised"] else None
    except _MCAP_ERRORS:
        summary = None
    info["indexed"] = summary is not None
    if summary is not None:
        info["compression"] = sorted({c.compression or "none" for c in summary.chunk_indexes}) or ["unchunked"]
    return info


def _record(f) -> tuple[dict, int] | None:
    """The fields of the ROS 1 record at the file's position and its data length (skipped), or None at the end."""
    head = f.read(4)
    if len(head) < 4:
        return None
    (length,) = struct.unpack("<I", head)
    if length > 1 << 20:
        return None  # not a record header: corrupt, stop listing
    fields = header_fields(f.read(length))
    raw = f.read(4)
    if len(raw) < 4:
        return None
    (size,) = struct.unpack("<I", raw)
    f.seek(size, os.SEEK_CUR)
    return fields, size


def _bag1_info(path: str) -> dict:
    """A ROS 1 bag's format version, chunk compressions and index."""
    info: dict = {"container": "ros1 bag", "version": "2.0"}
    compressions, chunks = set(), 0
    with open(path, "rb") as f:
        f.seek(len(ROS1_MAGIC))
        first = _record(f)
        index_pos = first[0].get(b"index_pos", b"") if first else b""
        info["finalised"] = len(index_pos) == 8 and struct.unpack("<Q", index_pos)[0] != 0
        for _ in range(MAX_RECORDS):
            rec = _record(f)
            if rec is None:
                break
            fields, _size = rec
            if fields.get(b"op") == bytes([_CHUNK_OP]):
                chunks += 1
                compressions.add(fields.get(b"compression", b"none").decode("ascii", "replace"))
    info.update(chunks=chunks, compression=sorted(compressions))
    return info


def _bag2_info(folder: str) -> dict:
    """A ROS 2 bag's metadata version, storage, compression and storage files."""
    meta = bag_metadata(Path(folder))
    files = [str(n) for n in meta.get("relative_file_paths") or []]
    mcaps = [os.path.join(folder, Path(n).name) for n in files if n.endswith(".mcap")]
    direct, _warnings = storage_files(Path(folder), meta)
    version = meta.get("version")
    return {
        "container": "ros2 bag",
        "version": version,
        "newer_than_known": isinstance(version, int) and version > KNOWN_VERSION,
        "storage": meta.get("storage_identifier"),
        "compression": meta.get("compression_format") or "none",
        "compression_mode": str(meta.get("compression_mode") or "none").lower(),
        "ros_distro": meta.get("ros_distro"),
        "files": files,
        "read_through_storage_files": direct is not None,
        "finalised": all(os.path.isfile(m) and _ends_with_magic(m) for m in mcaps),
    }


def container_info(path: str) -> dict | None:
    """What the container of the ROS log at ``path`` is (module docstring), or None for another format."""
    if path == "-":
        return None
    folder = _bag_folder(path)
    if folder is not None:
        return _bag2_info(folder)
    try:
        with open(path, "rb") as f:
            head = f.read(len(ROS1_MAGIC))
    except OSError:
        return None
    if head.startswith(MAGIC):
        return _mcap_info(path)
    if head.startswith(ROS1_MAGIC):
        return _bag1_info(path)
    return None
