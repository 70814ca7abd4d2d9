"""The one package that writes and reads MCAP logs (ROS 2 profile, CDR messages, zstd chunks).

Writing: `LogWriter` (`writer.py`) packs CDR by hand from the layouts in `cdr.py`. Reading:
`read_log` and `scan_log` (`reader.py`) walk the records themselves (`walk.py`), chunks
decompressed on worker threads (`chunks.py`) and scanned by compiled loops (`kernels.py`);
amr-tool's five types are decoded vectorised (`decode.py`), others through mcap_ros2
(`generic.py`), a String topic's text too (`strings.py`); damage is reported as warnings
(`damage.py`). A bag directory's split files are one log (`bag.py`). Only this package
imports mcap and mcap_ros2.
"""

from amr_tool.datasets.mcap.bag import is_bag_directory, log_files
from amr_tool.datasets.mcap.reader import LogScan, read_log, scan_log, summarize_times
from amr_tool.datasets.mcap.strings import first_string
from amr_tool.datasets.mcap.writer import COMPRESSIONS, PARTIAL_SUFFIX, LogWriter, run_metadata

__all__ = [
    "COMPRESSIONS",
    "PARTIAL_SUFFIX",
    "LogScan",
    "LogWriter",
    "first_string",
    "is_bag_directory",
    "log_files",
    "read_log",
    "run_metadata",
    "scan_log",
    "summarize_times",
]
