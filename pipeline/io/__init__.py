"""Readers from raw campaign files into the canonical streams (docs/CONTRACTS.md sections 4 and 6)."""
from .canonical import FileRead, ReaderError, StreamRead
from .dataflash import read_dataflash
from .manifest import Manifest, ManifestError, load_manifest, parse_manifest
from .mcap_reader import read_mcap
from .propose import propose_manifest
from .ros2_bag import read_ros2
from .stand_csv import read_stand_csv
from .ulog import read_ulog

__all__ = ["FileRead", "ReaderError", "StreamRead", "Manifest", "ManifestError", "load_manifest",
           "parse_manifest", "propose_manifest", "read_file", "READERS"]


def read_file(path, fmt: str, manifest: Manifest) -> FileRead:
    """Read one raw file of format ``fmt`` into canonical streams (raises ReaderError if unreadable)."""
    return READERS[fmt](path, manifest)


READERS = {"mcap": read_mcap, "stand_csv": read_stand_csv, "ulog": read_ulog, "dataflash": read_dataflash,
           "ros2": read_ros2}
