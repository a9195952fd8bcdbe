"""Errors raised by the bag layer.

Every error says which path (and, for file damage, which byte offset) it is about, so that a
command-line tool can print it as one line and exit instead of showing a traceback.
"""


class BagError(Exception):
    """Base class: anything wrong with a bag directory or an MCAP file."""


class BagNotFoundError(BagError):
    """The path given as a bag does not exist."""


class NotABagError(BagError):
    """The path exists but is neither a rosbag2 directory nor an MCAP file."""


class BagCorruptError(BagError):
    """The bag is damaged in a way that cannot be read around (bad CRC, undecodable chunk,
    unreadable metadata.yaml, a file listed in metadata.yaml that is missing)."""


class BagTruncatedError(BagError):
    """The MCAP file ends before its footer (the writer was killed). Everything up to the last
    complete record is still readable; `deform-sim bag repair BAG` rewrites a complete file."""


class BagExistsError(BagError):
    """The output directory already holds a bag and overwriting was not asked for."""
