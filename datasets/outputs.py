"""Atomic output writing for `amr-tool analyze`: one locked directory, whole files or none.

Every file is written under a temporary name in the same directory and moved into place with
`os.replace`, so a reader never sees half a file. A lock file in the directory makes a second run
writing there at the same time fail with `OutputBusyError` instead of interleaving files. Files
that are the run's inputs are never written over.
"""

from __future__ import annotations

import itertools
import json
import os
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

import numpy as np
import pandas as pd

from amr_tool.errors import OutputBusyError, OutputWriteError, UsageError

LOCK_NAME = ".amr-tool.lock"
_TUM_SPLIT_ROWS = 50_000  # below this one thread formats the TUM text


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class OutputDirectory:
    """A locked output directory. Use as a context manager; files appear atomically.

    path : the directory (created if missing). protect : input files that must not be written.
    """

    def __init__(self, path: str | Path, *, protect: Iterable[str | Path] = ()) -> None:
        self.path = Path(path)
        self._protect = [Path(p) for p in protect]
        self._lock: Path | None = None
        self.written: list[Path] = []

    def __enter__(self) -> OutputDirectory:
        self.path.mkdir(parents=True, exist_ok=True)
        lock = self.path / LOCK_NAME
        for _ in range(2):
            try:
                fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                if self._stale(lock):
                    lock.unlink(missing_ok=True)
                    continue
                raise OutputBusyError(
                    f"Output directory {self.path} is in use by another amr-tool run (lock file "
                    f"{lock}). Wait for it to finish or choose another -o DIR; if no other run is "
                    "going, delete the lock file."
                ) from None
            with os.fdopen(fd, "w") as f:
                f.write(f"{os.getpid()}\n")
            self._lock = lock
            return self
        raise OutputBusyError(f"Could not take the lock {lock}; delete it and retry.")

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._lock is not None:
            self._lock.unlink(missing_ok=True)
            self._lock = None

    @staticmethod
    def _stale(lock: Path) -> bool:
        """A lock whose writer process no longer exists (same host) is stale."""
        try:
            pid = int(lock.read_text().strip() or "0")
        except (OSError, ValueError):
            return False
        return pid > 0 and not _pid_alive(pid)

    def _target(self, name: str) -> Path:
        if self._lock is None:
            raise RuntimeError("OutputDirectory used outside its with-block")  # a bug
        if Path(name).name != name or name.startswith("."):
            raise ValueError(f"output name {name!r} must be a plain file name")  # a bug
        target = self.path / name
        for p in self._protect:
            if p.exists() and target.exists() and os.path.samefile(p, target):
                raise UsageError(f"Output {target} is an input of this run; choose another -o DIR.")
            if p.resolve() == target.resolve():
                raise UsageError(f"Output {target} is an input of this run; choose another -o DIR.")
        return target

    def discard(self, name: str) -> None:
        """Remove DIR/name if an earlier run left it (e.g. the file that marks outputs complete,
        which must not vouch for this run's files until this run writes it)."""
        self._target(name).unlink(missing_ok=True)

    def write_bytes(self, name: str, data: bytes) -> Path:
        """Write `data` to DIR/name atomically (temporary file + fsync + os.replace)."""
        return self.write_with(name, lambda f: f.write(data))

    def write_with(self, name: str, write: Callable[[BinaryIO], object]) -> Path:
        """DIR/name written atomically by `write(file)`: a temporary file in DIR, fsync,
        os.replace. Writers that stream (Parquet) need no copy of the whole file in memory."""
        target = self._target(name)
        tmp = self.path / f".{name}.{os.getpid()}.{threading.get_ident()}.tmp"
        try:
            with open(tmp, "wb") as f:
                write(f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except OSError as exc:
            raise OutputWriteError(
                f"Could not write {target}: {exc.strerror or exc}. Free space or fix the "
                f"permissions of {self.path}, or choose another -o DIR, and run again; the files "
                "already there are whole, and no metrics.json vouches for this run."
            ) from exc
        finally:
            tmp.unlink(missing_ok=True)
        self.written.append(target)
        return target

    def write_json(self, name: str, obj: Any) -> Path:
        text = json.dumps(obj, indent=2, sort_keys=True, default=_json_default, allow_nan=True)
        return self.write_bytes(name, (text + "\n").encode("utf-8"))

    def write_table(
        self, stem: str, df: pd.DataFrame, *, csv: bool = True
    ) -> tuple[Path, Path | None]:
        """Write `stem`.parquet and, if `csv`, `stem`.csv (pyarrow's writers: pandas' CSV is
        ~20x slower). Returns the paths (None for a CSV not written)."""
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        table = pa.Table.from_pandas(df, preserve_index=False)
        # Dictionary encoding only where values repeat (labels, kinds): on float columns it
        # is wasted work, and LZ4 compresses about as well as snappy at under half the CPU
        # (docs/PERFORMANCE.md).
        repeated = [f.name for f in table.schema if not pa.types.is_floating(f.type)]
        # Streamed into the file: no in-memory copy of the encoded file.
        parquet = self.write_with(
            f"{stem}.parquet",
            lambda f: pq.write_table(table, f, use_dictionary=repeated, compression="lz4"),
        )
        if not csv:
            return parquet, None
        return parquet, self.write_with(f"{stem}.csv", lambda f: pacsv.write_csv(table, f))

    def write_tum(
        self, name: str, t_ns: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, yaw_rad: np.ndarray
    ) -> Path:
        """A planar trajectory in TUM format: `timestamp x y z qx qy qz qw` (seconds, quat xyzw).

        The timestamp is written exactly (integer seconds, nine decimals) from the int64 stamps.
        """
        import pyarrow as pa
        import pyarrow.compute as pc
        import pyarrow.csv as pacsv

        half = 0.5 * np.asarray(yaw_rad, dtype=float)
        zeros = np.zeros_like(half)
        sec, nsec = np.divmod(np.asarray(t_ns, dtype=np.int64), 1_000_000_000)
        stamp = pc.binary_join_element_wise(
            pc.cast(pa.array(sec), pa.string()),
            pc.utf8_lpad(pc.cast(pa.array(nsec), pa.string()), width=9, padding="0"),
            ".",
        )
        columns = [stamp] + [
            pa.array(np.asarray(c, dtype=float))
            for c in (x_m, y_m, zeros, zeros, zeros, np.sin(half), np.cos(half))
        ]
        table = pa.table(columns, names=["timestamp", "x", "y", "z", "qx", "qy", "qz", "qw"])
        options = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")

        def text(rows: pa.Table) -> bytes:
            buf = pa.BufferOutputStream()
            pacsv.write_csv(rows, buf, write_options=options)
            return bytes(buf.getvalue())

        # Formatting floats is the cost and pyarrow's writer releases the GIL: row slices on
        # every core, joined in order, give the bytes one slice would.
        n_parts = min(os.cpu_count() or 1, 4) if table.num_rows >= _TUM_SPLIT_ROWS else 1
        bounds = np.linspace(0, table.num_rows, n_parts + 1).astype(int)
        slices = [table.slice(a, b - a) for a, b in itertools.pairwise(bounds)]
        if n_parts > 1:
            with ThreadPoolExecutor(n_parts) as pool:
                parts = list(pool.map(text, slices))
        else:
            parts = [text(slices[0])]

        def write(f: BinaryIO) -> None:
            f.write(b"# timestamp x y z qx qy qz qw\n")
            for part in parts:
                f.write(part)

        return self.write_with(name, write)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
