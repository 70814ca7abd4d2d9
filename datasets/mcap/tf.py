"""tf2_msgs/msg/TFMessage payloads (/tf, /tf_static) decoded into one row per transform.

A TFMessage holds a variable number of TransformStamped, each with two strings, so no fixed
layout fits; one compiled pass walks every payload's CDR (little-endian) and the frame names
are made unique with numpy. The topic's `TopicData` then has one row per transform:
`stamp_ns` its header stamp, `log_time_ns` its message's log time, `names` the frame names,
and the columns `parent_frame` and `child_frame` (indices into `names`, as float64),
`transform.translation.{x,y,z}` (m) and `transform.rotation.{x,y,z,w}`.
"""

from __future__ import annotations

import numba
import numpy as np

from amr_tool.datasets.mcap.decode import Decoded
from amr_tool.datasets.mcap.records import ChannelInfo, FileState

TF_COLUMNS = (
    "transform.translation.x",
    "transform.translation.y",
    "transform.translation.z",
    "transform.rotation.x",
    "transform.rotation.y",
    "transform.rotation.z",
    "transform.rotation.w",
)


@numba.njit(cache=True, nogil=True)
def _walk(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray, count_only: bool,
          msg: np.ndarray, stamps: np.ndarray, strs: np.ndarray, values: np.ndarray,
          ok: np.ndarray) -> int:  # fmt: skip
    """Transforms of every payload; count_only: only count them (ok[i] False: malformed).

    strs (n, 4): parent offset and length, child offset and length (without the NUL), absolute
    in buf; values (n, 7); msg (n,) the payload index of each transform.
    """
    k = 0
    for i in range(starts.shape[0]):
        base = starts[i] + 4  # after the encapsulation header
        end = starts[i] + lengths[i]
        if lengths[i] < 8 or buf[starts[i] + 1] != 1:  # little-endian CDR only
            ok[i] = False
            continue
        pos = base
        n = np.int64(0)
        for b in range(4):
            n |= np.int64(buf[pos + b]) << (8 * b)
        pos += 4
        k0 = k
        good = True
        for _ in range(n):
            pos += (-(pos - base)) % 4
            if pos + 8 > end:
                good = False
                break
            sec = np.int64(0)
            nsec = np.int64(0)
            for b in range(4):
                sec |= np.int64(buf[pos + b]) << (8 * b)
                nsec |= np.int64(buf[pos + 4 + b]) << (8 * b)
            if sec >= 1 << 31:
                sec -= 1 << 32
            pos += 8
            offs = np.zeros(4, np.int64)
            for s in range(2):
                pos += (-(pos - base)) % 4
                if pos + 4 > end:
                    good = False
                    break
                ln = np.int64(0)
                for b in range(4):
                    ln |= np.int64(buf[pos + b]) << (8 * b)
                pos += 4
                if ln < 1 or pos + ln > end:
                    good = False
                    break
                offs[2 * s] = pos
                offs[2 * s + 1] = ln - 1
                pos += ln
            if not good:
                break
            pos += (-(pos - base)) % 8
            if pos + 56 > end:
                good = False
                break
            if not count_only:
                msg[k] = i
                stamps[k] = sec * 1000000000 + nsec
                for j in range(4):
                    strs[k, j] = offs[j]
                for j in range(7):
                    values[k, j] = buf[pos + 8 * j : pos + 8 * j + 8].copy().view(np.float64)[0]
            pos += 56
            k += 1
        if not good:
            ok[i] = False
            k = k0
    return k


def decode_tf(
    info: ChannelInfo, rows: list[np.ndarray], times: np.ndarray, state: FileState
) -> list[Decoded]:
    """TFMessage payload rows ((N, length) uint8 blocks, in `times`' order) as one `Decoded` of
    one row per transform; malformed messages are counted as bad and skipped."""
    lengths = np.concatenate([np.full(r.shape[0], r.shape[1], np.int64) for r in rows])
    buf = np.concatenate([np.ascontiguousarray(r).reshape(-1) for r in rows])
    starts = np.r_[0, np.cumsum(lengths)[:-1]].astype(np.int64)
    ok = np.ones(len(lengths), dtype=np.bool_)
    empty_i = np.zeros(0, np.int64)
    n = _walk(buf, starts, lengths, True, empty_i, empty_i, np.zeros((0, 4), np.int64),
              np.zeros((0, 7)), ok)  # fmt: skip
    ok[:] = True
    msg = np.zeros(n, np.int64)
    stamps = np.zeros(n, np.int64)
    strs = np.zeros((n, 4), np.int64)
    values = np.zeros((n, 7))
    _walk(buf, starts, lengths, False, msg, stamps, strs, values, ok)
    bad = int(np.count_nonzero(~ok))
    if bad:
        state.bad_messages[info.id] += bad
    if n == 0:
        return []
    width = max(1, int(max(strs[:, 1].max(), strs[:, 3].max())))
    offsets = np.concatenate([strs[:, 0], strs[:, 2]])
    lens = np.concatenate([strs[:, 1], strs[:, 3]])
    idx = offsets[:, None] + np.arange(width)
    padded = np.where(np.arange(width) < lens[:, None], buf[np.minimum(idx, len(buf) - 1)], 0)
    fixed = np.ascontiguousarray(padded.astype(np.uint8)).view(f"S{width}").reshape(-1)
    unique, inverse = np.unique(fixed, return_inverse=True)
    names = tuple(u.decode("utf-8", errors="replace") for u in unique)
    index = inverse.reshape(-1).astype(np.float64)
    columns: dict[str, np.ndarray] = {"parent_frame": index[:n], "child_frame": index[n:]}
    columns.update({name: values[:, j] for j, name in enumerate(TF_COLUMNS)})
    return [Decoded(log_time_ns=times[msg], stamp_ns=stamps, columns=columns, names=names)]
