"""Readers from raw campaign files into the canonical streams (docs/CONTRACTS.md sections 4 and 6)."""
from .canonical import FileRead, ReaderError, StreamRead
from .manifest import Manifest, ManifestError, load_manifest, parse_manifest
from .propose import propose_manifest

__all__ = ["FileRead", "ReaderError", "StreamRead", "Manifest", "ManifestError", "load_manifest",
           "parse_manifest", "propose_manifest", "read_file", "READERS"]


def read_file(path, fmt: str, manifest: Manifest) -> FileRead:
    """Read one raw file of format ``fmt`` into canonical streams (raises ReaderError if unreadable)."""
    return READERS[fmt](path, manifest)


def _readers():
    from .dataflash import read_dataflash  # lazy: io.dataflash imports this module at its top (a top-level import would be circular)
    from .mcap_reader import read_mcap  # lazy: io.mcap_reader imports this module at its top (a top-level import would be circular)
    from .ros2_bag import read_ros2  # lazy: io.ros2_bag imports this module at its top (a top-level import would be circular)
    from .stand_csv import read_stand_csv  # lazy: io.stand_csv imports this module at its top (a top-level import would be circular)
    from .ulog import read_ulog  # lazy: io.ulog imports this module at its top (a top-level import would be circular)
    return {"mcap": read_mcap, "stand_csv": read_stand_csv, "ulog": read_ulog, "dataflash": read_dataflash,
            "ros2": read_ros2}


READERS = _readers()
