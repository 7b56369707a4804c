"""The results of a sweep on disk, chunk by chunk, so that an interrupted sweep loses nothing.

Problem solved
--------------
A long sweep may be stopped by Ctrl-C, a killed client or a lost machine.
Every chunk's records are appended, as soon as the chunk is back, to
``sweep-records.jsonl`` in the output folder: JSON lines, one object per
start with the same keys on every line (``chunk``, ``point``, ``index``,
``x0``, ``satisfied``, ``robustness``, ``qp_failures``, ``max_slack``,
``diverged``, ``failed``, ``error`` and one column per swept parameter), so
that ``pandas.read_json(path, lines=True)`` loads it as a table (an
infinite robustness is written ``-Infinity``, which Python's `json` and
pandas read). ``sweep-manifest.json`` beside it records what the sweep is
(the spec's content, the sampling, the seed, the parameters, the chunks);
``--resume`` checks that the command asks for the same sweep, keeps the
chunks whose records are all there and computes only the others
(``docs/sweeps.md``). Floats are written with ``repr``, so records read back
are the records written, and the final report is identical to an
uninterrupted run's.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from stlqp.core.errors import SweepInputError
from stlqp.sweep_chunk import SweepRecord

__all__ = ["SweepStore", "RECORDS_FILE", "MANIFEST_FILE", "record_line", "record_from_line"]

RECORDS_FILE = "sweep-records.jsonl"
MANIFEST_FILE = "sweep-manifest.json"

_RECORD_KEYS = tuple(SweepRecord.__dataclass_fields__)


def record_line(chunk: int, record: SweepRecord, columns: Mapping[str, float | int]) -> str:
    """One line of ``sweep-records.jsonl`` (without the newline)."""
    data: dict[str, Any] = {"chunk": chunk}
    data.update(asdict(record))
    data["x0"] = list(record.x0)
    for key, value in columns.items():
        data.setdefault(key, value)
    return json.dumps(data)


def record_from_line(data: Mapping[str, Any]) -> SweepRecord:
    """The [`SweepRecord`][stlqp.sweep_chunk.SweepRecord] of one parsed line."""
    values = {key: data[key] for key in _RECORD_KEYS}
    values["x0"] = tuple(float(v) for v in values["x0"])
    values["robustness"] = float(values["robustness"])
    values["max_slack"] = float(values["max_slack"])
    return SweepRecord(**values)


def _normal(value: Any) -> Any:
    """``value`` as JSON reads it back (tuples as lists), for comparisons with a stored manifest."""
    return json.loads(json.dumps(value))


@dataclass(frozen=True)
class SweepStore:
    """``sweep-records.jsonl`` and ``sweep-manifest.json`` in ``folder``.

    Attributes
    ----------
    folder : Path
        The sweep's output folder (``--out``).
    """

    folder: Path

    @property
    def records_path(self) -> Path:
        """The JSON-lines file of the records."""
        return Path(self.folder) / RECORDS_FILE

    @property
    def manifest_path(self) -> Path:
        """The description of the sweep the records belong to."""
        return Path(self.folder) / MANIFEST_FILE

    def start(self, manifest: Mapping[str, Any]) -> None:
        """Begin a new sweep: write ``manifest``, empty the records file."""
        Path(self.folder).mkdir(parents=True, exist_ok=True)
        self._replace(self.manifest_path, json.dumps(_normal(dict(manifest)), indent=1) + "\n")
        self._replace(self.records_path, "")

    def resume(self, manifest: Mapping[str, Any], chunk_sizes: Mapping[int, int]) -> dict[int, list[SweepRecord]]:
        """The complete chunks kept from an interrupted sweep that ``manifest`` describes.

        Parameters
        ----------
        manifest : mapping
            What this command asks for; must equal the stored manifest.
        chunk_sizes : mapping int -> int
            Number of starts of every chunk: a chunk is kept when all of them are there.

        Returns
        -------
        dict
            ``{chunk: records}``. The records file is rewritten with just these
            (a line cut short by an interruption, and the lines of a chunk not
            complete, are dropped).

        Raises
        ------
        SweepInputError
            No sweep in the folder, or one of other settings (naming the first that differs).
        """
        if not self.manifest_path.is_file():
            raise SweepInputError(f"--resume: {self.folder} holds no sweep to resume (no {MANIFEST_FILE})")
        try:
            stored = json.loads(self.manifest_path.read_text())
        except (OSError, ValueError) as exc:
            raise SweepInputError(f"--resume: {self.manifest_path}: cannot read it: {exc}") from None
        asked = _normal(dict(manifest))
        for key in list(asked) + [k for k in stored if k not in asked]:
            if stored.get(key) != asked.get(key):
                raise SweepInputError(
                    f"--resume: {self.manifest_path}: {key}: the sweep there has {_short(stored.get(key))}, "
                    f"this command {_short(asked.get(key))}; give the same settings, or leave out --resume"
                )
        kept = self._complete_chunks(chunk_sizes)
        self._replace(self.records_path, "".join(line + "\n" for lines in kept.values() for line, _ in lines))
        return {chunk: [record for _, record in lines] for chunk, lines in kept.items()}

    def kept(self, chunk_sizes: Mapping[int, int]) -> int:
        """Number of chunks whose records are all in the file (after an interruption)."""
        return len(self._complete_chunks(chunk_sizes))

    def append(self, chunk: int, records: Iterable[SweepRecord], columns: Mapping[str, float | int]) -> None:
        """Append the records of ``chunk`` (one write, flushed to disk)."""
        text = "".join(record_line(chunk, r, columns) + "\n" for r in records)
        with self.records_path.open("a") as out:
            out.write(text)
            out.flush()
            os.fsync(out.fileno())

    def _complete_chunks(self, chunk_sizes: Mapping[int, int]) -> dict[int, list[tuple[str, SweepRecord]]]:
        by_chunk: dict[int, dict[int, tuple[str, SweepRecord]]] = {}
        if self.records_path.is_file():
            with self.records_path.open() as lines:
                for line in lines:
                    if not line.endswith("\n"):
                        break  # cut short by the interruption
                    try:
                        data = json.loads(line)
                        record = record_from_line(data)
                        chunk = int(data["chunk"])
                    except (ValueError, KeyError, TypeError):
                        break  # a damaged tail: what follows is recomputed
                    by_chunk.setdefault(chunk, {})[record.index] = (line.rstrip("\n"), record)
        return {
            chunk: [entries[i] for i in sorted(entries)]
            for chunk, entries in sorted(by_chunk.items())
            if len(entries) == chunk_sizes.get(chunk, -1)
        }

    @staticmethod
    def _replace(path: Path, text: str) -> None:
        """Write ``text`` to ``path`` through a temporary file (never half a file)."""
        partial = path.with_name(path.name + ".partial")
        partial.write_text(text)
        os.replace(partial, path)


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 80 else text[:77] + "..."
