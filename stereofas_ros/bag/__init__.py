"""rosbag2 (MCAP) recordings: writer, reader and playback, info, repair.

Modules: ``typestore`` (types, QoS, hashes), ``writer`` (BagWriter) and ``mcapchunks`` (its
zero-copy chunks and CRCs), ``queued_writer`` (a writer thread in front of it), ``sequence``
(drop counting), ``outages`` (gaps of a stream), ``reader`` (BagPlayback, summaries),
``info`` (bag info), ``replay`` (clock, topic selection), ``layout`` (find/check a bag,
recording locks), ``metadata_yaml`` (rosbag2 metadata.yaml), ``mcaprecords`` /
``mcapsummary`` (MCAP records and summaries through the ``mcap`` library), ``mcapverify``
(CRC-checked reading, ``bag info --verify``), ``rebuild`` (damaged MCAP -> complete one),
``sqlite`` (.db3 bags), ``repair`` (repair_bag).
"""

from stereofas_ros.bag.info import bag_info, rate_hz
from stereofas_ros.bag.layout import (
    SQLITE_MAGIC,
    BagLayout,
    being_recorded,
    check_bag,
    find_bag,
    lock_for_writing,
    mcap_problem,
    sqlite_problem,
)
from stereofas_ros.bag.mcaprecords import (
    MCAP_MAGIC,
    OP_ATTACHMENT,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    OP_SUMMARY_OFFSET,
    ROSBAG2_METADATA_NAME,
    ChannelInfo,
    McapScan,
    SchemaInfo,
)
from stereofas_ros.bag.mcapsummary import mcap_topic_times
from stereofas_ros.bag.mcapverify import McapVerification, verify_bag, verify_mcap
from stereofas_ros.bag.metadata_yaml import (
    METADATA_KEY,
    METADATA_YAML,
    STORAGE_SUFFIX,
    FileStats,
    metadata_yaml_text,
    rosbag2_metadata,
    topic_entry,
    write_metadata_yaml,
)
from stereofas_ros.bag.outages import OUTAGE_PERIODS, Outage, OutageTracker
from stereofas_ros.bag.queued_writer import MAX_QUEUED_BYTES, QueuedBagWriter
from stereofas_ros.bag.reader import BagPlayback, BagTopic, read_bag_summary
from stereofas_ros.bag.rebuild import CHUNK_TARGET_BYTES, rebuild_mcap
from stereofas_ros.bag.repair import RepairReport, repair_bag
from stereofas_ros.bag.replay import ALL_TOPICS, ReplayClock, parse_remaps, select_topics
from stereofas_ros.bag.sequence import SEQUENCE_NUMBER_UNSUPPORTED, SequenceTracker
from stereofas_ros.bag.sqlite import sqlite_topic_times
from stereofas_ros.bag.typestore import default_typestore, make_qos
from stereofas_ros.bag.writer import (
    BAG_VERSION,
    FLUSH_INTERVAL_S,
    FSYNC_INTERVAL_S,
    HOUSEKEEPING_PERIOD_S,
    METADATA_INTERVAL_S,
    BagWriter,
    TopicStats,
)

__all__ = [
    'ALL_TOPICS',
    'BAG_VERSION',
    'BagLayout',
    'BagPlayback',
    'BagTopic',
    'BagWriter',
    'QueuedBagWriter',
    'MAX_QUEUED_BYTES',
    'CHUNK_TARGET_BYTES',
    'ChannelInfo',
    'FLUSH_INTERVAL_S',
    'FSYNC_INTERVAL_S',
    'FileStats',
    'HOUSEKEEPING_PERIOD_S',
    'MCAP_MAGIC',
    'METADATA_INTERVAL_S',
    'METADATA_KEY',
    'METADATA_YAML',
    'McapScan',
    'McapVerification',
    'OP_ATTACHMENT',
    'OP_ATTACHMENT_INDEX',
    'OP_CHANNEL',
    'OP_CHUNK',
    'OP_CHUNK_INDEX',
    'OP_DATA_END',
    'OP_FOOTER',
    'OP_HEADER',
    'OP_MESSAGE',
    'OP_MESSAGE_INDEX',
    'OP_METADATA',
    'OP_METADATA_INDEX',
    'OP_SCHEMA',
    'OP_STATISTICS',
    'OP_SUMMARY_OFFSET',
    'OUTAGE_PERIODS',
    'Outage',
    'OutageTracker',
    'ROSBAG2_METADATA_NAME',
    'RepairReport',
    'ReplayClock',
    'SEQUENCE_NUMBER_UNSUPPORTED',
    'SQLITE_MAGIC',
    'STORAGE_SUFFIX',
    'SchemaInfo',
    'SequenceTracker',
    'TopicStats',
    'bag_info',
    'being_recorded',
    'check_bag',
    'default_typestore',
    'find_bag',
    'lock_for_writing',
    'make_qos',
    'mcap_problem',
    'mcap_topic_times',
    'metadata_yaml_text',
    'parse_remaps',
    'rate_hz',
    'read_bag_summary',
    'rebuild_mcap',
    'repair_bag',
    'rosbag2_metadata',
    'select_topics',
    'sqlite_problem',
    'sqlite_topic_times',
    'topic_entry',
    'verify_bag',
    'verify_mcap',
    'write_metadata_yaml',
]
