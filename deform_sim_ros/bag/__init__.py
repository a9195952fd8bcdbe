"""rosbag2-compatible bags (metadata.yaml v9 + MCAP), no rclpy needed.

    from deform_sim_ros.bag import BagWriter, BagReader
    with BagWriter("bags/session") as w:
        w.add_topic("/probe/wrench", "geometry_msgs/msg/WrenchStamped", [qos.profile()])
        w.write("/probe/wrench", cdr_bytes, log_time_ns)
    for m in BagReader("bags/session").messages():
        m.topic, m.type, m.data, m.log_time_ns
"""
from .errors import (BagCorruptError, BagError, BagExistsError, BagNotFoundError,
                     BagTruncatedError, NotABagError)
from .metadata import BagMetadata, FileInfo, TopicInfo
from .reader import BagMessage, BagReader
from .writer import BagWriter

__all__ = [
    "BagCorruptError", "BagError", "BagExistsError", "BagNotFoundError", "BagTruncatedError",
    "NotABagError", "BagMetadata", "FileInfo", "TopicInfo", "BagMessage", "BagReader", "BagWriter",
]
