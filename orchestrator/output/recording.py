"""Recorders of the master (`heli3dof.sim.recorder.Recorder`): where a run's samples go while it runs.

The master hands every sample over in chunks (rows of the columns of SIGNALS); a recorder keeps
what it wants, so that a run's memory does not grow with its length:

- `heli3dof.sim.recorder.MemoryRecorder`: every n-th sample in memory (the Result's `data`);
- `SummaryRecorder`: nothing (batch runs that keep only their metrics);
- `FileRecorder`: every n-th sample and the last, the selected signals, streamed into the files
  of a folder it is given: `signals.csv` (as `output.results.write_csv` writes it), `signals.mat`
  (as `output.results.write_mat`: assembled at the end from one raw column file per signal) and
  `signals.parquet` (one row group per chunk, pyarrow), or another stem than `signals`;
  optionally also kept in memory (for figures). Each file is written under a temporary name
  and renamed when the run has ended (removed if it fails).
"""

from __future__ import annotations

import io
import itertools
import os
import struct
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..atomic import temporary_file
from ..errors import Heli3DoFError
from ..sim.loop import COLUMN, SIGNALS, Result
from ..sim.recorder import MemoryRecorder
from .numbers import csv_rows

STREAM_FORMATS = ("csv", "mat", "parquet")


class SummaryRecorder:
    """Keeps no samples: the Result has no rows (its metrics come from the master)."""

    wants_samples = False  # the master need not make them

    def add(self, start: int, rows: np.ndarray) -> None:
        pass

    def finish(self, status: str, message: str) -> Result:
        return Result(np.zeros((0, len(SIGNALS))), status, message)


class FileRecorder:
    """Streams every `every`-th sample of `n` (and the last) into `folder` (see the module)."""

    def __init__(self, folder: Path, formats: Sequence[str], n: int, every: int = 1,
                 signals: Sequence[str] | None = None, keep: bool = False,
                 info: Mapping[str, Any] | None = None, stem: str = "signals") -> None:
        self.folder, self.n, self.every, self.stem = Path(folder), n, max(1, int(every)), stem
        self.names = list(SIGNALS) if signals is None else ["time", *(s for s in signals if s != "time")]
        unknown = [s for s in self.names if s not in COLUMN]
        if unknown:
            raise KeyError(f"unknown signals {unknown}")
        self.columns = [COLUMN[s] for s in self.names]
        self.info = dict(info or {})
        self.memory = MemoryRecorder(n, every) if keep else None
        self.count = 0
        self.t_end = 0.0
        self._open: list[tuple[str, IO[Any]]] = []  # (temporary path, file)
        self._final: list[tuple[str, Path]] = []    # (temporary path, final path)
        self._csv: IO[str] | None = None
        self._raw: list[IO[bytes]] = []
        self._parquet: Any = None
        try:
            for fmt in dict.fromkeys(formats):
                if fmt not in STREAM_FORMATS:
                    raise ValueError(f"FileRecorder: format {fmt!r} is not one of {STREAM_FORMATS}")
                getattr(self, f"_start_{fmt}")()
        except BaseException:
            self.abort()
            raise

    # ---- the files -----------------------------------------------------------------------------
    def _file(self, final: Path, mode: str) -> IO[Any]:
        fd, tmp = temporary_file(final)
        f = os.fdopen(fd, mode)
        self._open.append((tmp, f))
        self._final.append((tmp, final))
        return f

    def _scratch(self, name: str) -> IO[bytes]:
        fd, tmp = temporary_file(self.folder / name)
        os.close(fd)
        f = open(tmp, "w+b")  # noqa: SIM115 - closed by finish or abort
        self._open.append((tmp, f))
        return f

    def _start_csv(self) -> None:
        self._csv = self._file(self.folder / f"{self.stem}.csv", "w")
        self._csv.write(",".join(f'"{n}"' for n in self.names) + "\n")

    def _start_mat(self) -> None:
        self._mat = self.folder / f"{self.stem}.mat"
        self._raw = [self._scratch(f"{self.stem}-column{i}.raw") for i in range(len(self.names))]

    def _start_parquet(self) -> None:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise Heli3DoFError("the parquet output format needs pyarrow (pip install 'heli3dof[parquet]')") \
                from None
        self._pa = pa
        schema = pa.schema([(n, pa.float64()) for n in self.names])
        self._parquet = pq.ParquetWriter(self._file(self.folder / f"{self.stem}.parquet", "wb"), schema)

    # ---- the recorder ----------------------------------------------------------------------------
    def add(self, start: int, rows: np.ndarray) -> None:
        if self.memory is not None:
            self.memory.add(start, rows)
        if self.every > 1:
            index = np.arange(start, start + len(rows))
            rows = rows[(index % self.every == 0) | (index == self.n - 1)]
        if not len(rows):
            return
        data = rows[:, self.columns]
        self.count += len(data)
        self.t_end = float(data[-1, 0])
        if self._csv is not None:
            self._csv.write(csv_rows(data))
        for j, f in enumerate(self._raw):
            f.write(np.ascontiguousarray(data[:, j]).tobytes())
        if self._parquet is not None:
            pa = self._pa
            self._parquet.write_table(pa.table({n: data[:, j] for j, n in enumerate(self.names)}))

    def finish(self, status: str, message: str) -> Result:
        """Close the files and give them their names; the Result holds the samples kept in memory
        (none unless `keep`)."""
        try:
            if self._parquet is not None:
                self._parquet.close()
            if self._raw:
                self._write_mat(status, message)
            for _, f in self._open:
                f.close()
            for tmp, final in self._final:
                os.replace(tmp, final)
        finally:
            self.abort()  # the raw column files (and everything after an error)
        if self.memory is not None:
            return self.memory.finish(status, message)
        return Result(np.zeros((0, len(SIGNALS))), status, message)

    def abort(self) -> None:
        """Close the files and remove those not renamed (all of them after an error)."""
        for tmp, f in self._open:
            f.close()
            if os.path.exists(tmp):
                os.unlink(tmp)
        self._open = []

    # ---- MAT ---------------------------------------------------------------------------------
    def _write_mat(self, status: str, message: str) -> None:
        """Level 5 MAT file: one compressed double column per signal (streamed from its raw file),
        then the `units` and `info` structs as scipy writes them (as `results_io.write_mat`)."""
        import scipy.io

        f = self._file(self._mat, "wb")
        head = b"MATLAB 5.0 MAT-file, written by heli3dof (streamed)"
        f.write(head.ljust(116, b" ") + b"\x00" * 8 + struct.pack("<H", 0x0100) + b"IM")
        for name, raw in zip(self.names, self._raw, strict=True):
            raw.flush()
            raw.seek(0)
            _compressed_column(f, name, self.count, raw)
        units = {n: SIGNALS[n] for n in self.names}
        info = {"status": status, "message": message, "t_end": self.t_end, **self.info}
        tail = io.BytesIO()
        scipy.io.savemat(tail, {"units": units, "info": info}, long_field_names=True, do_compression=True,
                         oned_as="column")
        f.write(tail.getvalue()[128:])


def _element(kind: int, data: bytes) -> bytes:
    """A MAT-5 data element: tag (type, bytes) and the data padded to 8 bytes."""
    if len(data) <= 4:  # small element format
        return struct.pack("<HH", kind, len(data)) + data.ljust(4, b"\x00")
    return struct.pack("<II", kind, len(data)) + data + b"\x00" * (-len(data) % 8)


def _compressed_column(f: IO[bytes], name: str, n: int, raw: IO[bytes]) -> None:
    """Write `name` as an n x 1 double matrix in a miCOMPRESSED element, data from `raw`."""
    MI_INT8, MI_INT32, MI_UINT32, MI_DOUBLE, MI_MATRIX, MI_COMPRESSED, MX_DOUBLE = 1, 5, 6, 9, 14, 15, 6
    parts = (_element(MI_UINT32, struct.pack("<II", MX_DOUBLE, 0))
             + _element(MI_INT32, struct.pack("<ii", n, 1)) + _element(MI_INT8, name.encode()))
    size_of_matrix = len(parts) + 8 + 8 * n
    matrix_head = struct.pack("<II", MI_MATRIX, size_of_matrix) + parts + struct.pack("<II", MI_DOUBLE, 8 * n)
    start = f.tell()
    f.write(struct.pack("<II", MI_COMPRESSED, 0))  # its length is patched below
    z = zlib.compressobj()
    size = 0
    for block in itertools.chain([matrix_head], iter(lambda: raw.read(1 << 20), b"")):
        out = z.compress(block)
        size += len(out)
        f.write(out)
    out = z.flush()
    size += len(out)
    f.write(out)
    end = f.tell()
    f.seek(start + 4)
    f.write(struct.pack("<I", size))
    f.seek(end)


def scenario_recorder(folder: Path, scenario: Any, n: int) -> FileRecorder:
    """The recorder of a scenario's run (`heli3dof.experiment.run.run_scenario`): its signal files
    into `folder`, and in memory what its figures show (every `output.interval`)."""
    from .results import scenario_title

    out = scenario.output
    return FileRecorder(folder, [f for f in out.formats if f in STREAM_FORMATS], n, out.every, out.signals,
                        keep=any(f in ("png", "svg") for f in out.formats),
                        info={"title": scenario_title(scenario)})
