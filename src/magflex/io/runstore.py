"""The output folder of one run, written so that it survives a kill and resumes exactly.

Files (all in ``folder``):

* ``run.json`` -- the run's signature (a digest of everything that determines its result:
  the design, the sweep, the model and solver choices, the magflex version and a digest of
  its source code), its metadata, and ``complete: true`` once every output is written.
  Written atomically.
* ``journal.jsonl`` -- append-only records, one JSON object per line, flushed and fsync'ed
  line by line (``magflex simulate``'s time steps: flushed, fsync'ed before each checkpoint): ``{"type": "point", ...}`` per traced state, ``{"type": "trace_end", ...}``,
  ``{"type": "step", ...}`` per load-controlled state (see :mod:`magflex.coupled.continuation`).
  Its first line is a header with the signature.  A truncated last line (a kill during a
  write) is dropped with a message.
* whatever the run writes through :meth:`RunStore.path` (written atomically by the io helpers).

A folder that holds a run with another signature is not resumed: the store says so and
starts afresh (its journal is replaced).  A folder whose run is complete is reused as is.
"""
from __future__ import annotations

import hashlib
import json
import sys
import warnings
from pathlib import Path

from .checkpoint import checkpoint
from .files import append_jsonl, outdir, read_jsonl, write_json

JOURNAL = "journal.jsonl"
RUN = "run.json"


def source_digest() -> str:
    """Digest of magflex's own source files: a run is resumed only by the same code."""
    if not hasattr(source_digest, "_value"):
        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
        source_digest._value = h.hexdigest()[:16]
    return source_digest._value


def provenance() -> dict:
    """What wrote a result: ``{"magflex": version, "source": source_digest()}`` (the figure
    summaries carry it; the report calls a set written by other code stale)."""
    from .. import __version__

    return {"magflex": __version__, "source": source_digest()}


def signature(obj) -> str:
    """A 16-hex digest of a JSON-able description of a run (plus the code's digest)."""
    from .. import __version__

    raw = json.dumps({"run": obj, "magflex": __version__, "source": source_digest()},
                     sort_keys=True, default=str)
    return hashlib.sha256(raw.encode()).hexdigest()[:16]


class RunStore:
    """An output folder with a journal; see the module docstring.

    ``resume=False`` ignores (and replaces) what the folder holds.  ``notes`` collects what
    the store decided (resumed, started afresh and why) for the caller to print.
    """

    def __init__(self, folder, sig: str, meta: dict | None = None, resume: bool = True):
        self.folder = outdir(folder)
        self.sig = sig
        self.meta = dict(meta or {})
        self.notes: list[str] = []
        self.records: list[dict] = []
        self.previous = None
        run = self.folder / RUN
        journal = self.folder / JOURNAL
        old = None
        if run.exists():
            try:
                old = json.loads(run.read_text())
            except json.JSONDecodeError:
                self.notes.append(f"{run} is not readable JSON: starting afresh")
        if old is not None and old.get("signature") != sig:
            kept = self._supersede(old)
            self.notes.append(f"{self.folder} holds a run of another design, model or magflex "
                              f"version (signature {old.get('signature')} != {sig}): not resumed; "
                              f"starting afresh (its files are kept in {kept})")
            old = None
        if not resume and (old is not None or journal.exists()):
            kept = self._supersede(old or {})
            self.notes.append(f"--restart: the previous run in this folder is not used (its files "
                              f"are kept in {kept})")
            old = None
        if old is not None and journal.exists():
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                recs = read_jsonl(journal)
            for w in caught:
                self.notes.append(str(w.message))
            if recs and recs[0].get("type") == "header" and recs[0].get("signature") == sig:
                self.records = recs[1:]
                self.previous = old
            else:
                self.notes.append(f"{journal} is not the journal of this run: starting afresh")
        if self.previous is None:
            write_json(run, {"signature": sig, "complete": False, **self.meta})
            self._open("w")
            append_jsonl(self._fh, {"type": "header", "signature": sig})
        else:
            # drop a truncated tail for good: rewrite the journal with the complete records
            self._rewrite()

    def _supersede(self, old: dict) -> Path:
        """Move the files of a previous run out of the way (nothing is lost)."""
        dest = self.folder / f"superseded-{old.get('signature') or 'unknown'}"
        dest.mkdir(exist_ok=True)
        for name in [RUN, JOURNAL, *old.get("files", [])]:
            f = self.folder / name
            if f.exists() and f.is_file():
                f.replace(dest / name)
        return dest

    # -- journal ----------------------------------------------------------------------------
    def _open(self, mode):
        self._fh = (self.folder / JOURNAL).open(mode, encoding="utf-8")

    def _rewrite(self):
        from .files import atomic_write_text, to_json

        lines = [to_json({"type": "header", "signature": self.sig})]
        lines += [to_json(r) for r in self.records]
        atomic_write_text(self.folder / JOURNAL, "\n".join(lines) + "\n")
        self._open("a")

    def _append(self, rec, sync=True):
        append_jsonl(self._fh, rec, sync=sync)

    def sync(self):
        """fsync the journal (after records appended with ``sync=False``)."""
        import os

        self._fh.flush()
        os.fsync(self._fh.fileno())

    def trace_point(self, rec):
        self._append({"type": "point", **rec})
        self._n_points = getattr(self, "_n_points", self.count("point")) + 1
        checkpoint("trace", self._n_points)

    def trace_end(self, rec):
        self._append({"type": "trace_end", **rec})

    def step(self, rec):
        self._append({"type": "step", **rec})
        self._n_steps = getattr(self, "_n_steps", self.count("step")) + 1
        checkpoint("step", self._n_steps)

    def record(self, kind, rec, sync=True):
        """Append a record of another kind (e.g. a time step of ``magflex simulate``);
        ``sync=False``: flushed only (a caller that fsyncs with :meth:`sync` before each of
        its checkpoints: the records a checkpoint needs then survive a crash too)."""
        self._append({"type": kind, **rec}, sync=sync)

    def truncate(self, keep):
        """Keep only the records ``keep`` (a resumed run drops those after its checkpoint)."""
        self.records = list(keep)
        self._rewrite()

    def _iter(self, kind):
        return (r for r in self.records if r.get("type") == kind)

    def count(self, kind) -> int:
        return sum(1 for _ in self._iter(kind))

    def resume_records(self) -> dict:
        """{"points": [...], "trace_end": record or None, "steps": [...]} read back."""
        ends = list(self._iter("trace_end"))
        if self.records:
            self.notes.append(f"resuming from {len(self.records)} journal records in "
                              f"{self.folder / JOURNAL}")
        return {"points": list(self._iter("point")), "trace_end": ends[-1] if ends else None,
                "steps": list(self._iter("step"))}

    # -- outputs ----------------------------------------------------------------------------
    def path(self, name) -> Path:
        return self.folder / name

    def finished(self):
        """The saved run record when the folder's run is complete and its files exist."""
        if not (self.previous and self.previous.get("complete")):
            return None
        files = self.previous.get("files", [])
        if all((self.folder / f).exists() for f in files):
            return self.previous
        self.notes.append("the previous run is complete but some of its files are missing: "
                          "writing them again")
        return None

    def complete(self, files, **extra):
        """Mark the run complete (after every output is written)."""
        checkpoint("complete")
        self.close()
        write_json(self.folder / RUN, {"signature": self.sig, "complete": True, "files": list(files),
                                       **self.meta, **extra})

    def close(self):
        fh = getattr(self, "_fh", None)
        if fh is not None and not fh.closed:
            fh.close()

    def print_notes(self, stream=None):
        for n in self.notes:
            print(f"magflex: note: {n}", file=stream or sys.stderr)

