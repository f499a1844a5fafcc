"""The jobs of a batch: inputs (pattern files, bundled names, folders, globs, manifest CSVs) with
their options (engine.options names: the command line's, then a manifest row's), each named by a
hash of what decides its result: the pattern's bytes, the body's bytes, every resolved option (but
the wall cap) and the engine build. A re-run finds finished jobs by that name; a changed input has
a new one."""

from __future__ import annotations

import csv
import dataclasses
import functools
import glob
import hashlib
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Optional

RECORD_FORMAT = "seamsim-batch/1"
NOT_IN_HASH = ("wall_cap_s",)  # caps decide whether a job finishes, never what it finishes with


class BatchError(Exception):
    """A problem with the batch as a whole (its inputs, its output folder): exit 2 with this message."""


@dataclass
class Job:
    """One assembly: a pattern file with its options (flat engine.options names, body an absolute
    path or default / none). error: the input cannot run (a bad manifest value, a missing file)."""

    source: str  # what the user gave (a path, a glob's match, a bundled name)
    pattern: Path
    options: dict[str, Any] = field(default_factory=dict)
    row: Optional[int] = None  # the manifest row
    error: Optional[str] = None
    id: str = ""

    @property
    def body(self) -> str:
        return str(self.options.get("body", "default"))


@functools.lru_cache(maxsize=1)
def engine_build() -> str:
    """The engine's version and a hash of its sources and fabric presets: a result names the code
    that made it, so a changed engine redoes the batch (and a Ray worker with another build refuses)."""
    import engine
    root = Path(engine.__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.glob("*.py")) + sorted((root / "assets" / "fabrics").glob("*")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return f"{engine.__version__}+{h.hexdigest()[:12]}"


@functools.lru_cache(maxsize=64)
def _file_sha(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def body_digest(body: str) -> str:
    """What a body contributes to a job's name: its mesh file's bytes (the bundled one for default)."""
    if body == "none":
        return "none"
    if body == "default":
        from engine.body import DEFAULT_BODY
        return _file_sha(str(DEFAULT_BODY))
    return _file_sha(body)


def job_id(pattern_bytes: bytes, options: dict[str, Any]) -> str:
    """The job's name: sha256 of (pattern bytes, body bytes, every resolved option, engine build)."""
    from engine.options import options_from_flat
    resolved = dataclasses.asdict(options_from_flat(options))
    resolved["body"] = body_digest(str(resolved["body"]))
    for k in NOT_IN_HASH:
        resolved["sim"].pop(k, None)
    h = hashlib.sha256()
    for part in (RECORD_FORMAT.encode(), engine_build().encode(), hashlib.sha256(pattern_bytes).digest(),
                 json.dumps(resolved, sort_keys=True).encode()):
        h.update(part + b"\0")
    return h.hexdigest()[:20]


def _is_pattern_file(p: Path) -> bool:
    """A folder's JSON files that are patterns: GarmentCode specifications by name, ours by content."""
    if p.name.endswith("_specification.json"):
        return True
    try:
        data = json.loads(p.read_bytes())
    except (OSError, ValueError):
        return True  # a broken pattern is a failed row, not a silently skipped file
    return isinstance(data, dict) and ("pieces" in data or "pattern" in data)


def _cell_value(name: str, text: str, types: dict[str, str]) -> Any:
    """A manifest cell as the option's type (engine.options.describe); ValueError names the option."""
    t = types[name]
    text = text.strip()
    if t == "bool":
        low = text.lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"option {name}: must be true or false, not {text!r}")
    if t in ("int", "float"):
        try:
            return int(text) if t == "int" else float(text)
        except ValueError:
            raise ValueError(f"option {name}: not a{'n integer' if t == 'int' else ' number'}: {text!r}") from None
    return text


def _absolute_body(body: Any, base: Path) -> Any:
    if isinstance(body, str) and body not in ("default", "none"):
        return str((base / body).resolve())
    return body


def read_manifest(path: Path, base: dict[str, Any]) -> list[Job]:
    """One job per row: a `pattern` column (paths relative to the CSV's folder, or bundled names) and any option
    columns (body, fabric, cell_cm, seed, ... as engine.options names them); an empty cell keeps the
    command line's value. A bad value makes that row a failed job, naming the row and the option."""
    from engine.catalogue import resolve_pattern_path
    from engine.options import describe, options_from_flat
    types = {d["name"]: d["type"] for d in describe()}
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as e:
        raise BatchError(f"{path}: cannot read the manifest ({e.strerror or e})") from None
    reader = csv.DictReader(io.StringIO(text))
    cols = [c.strip() for c in (reader.fieldnames or [])]
    if "pattern" not in cols:
        raise BatchError(f"{path}: a manifest needs a 'pattern' column (has: {', '.join(cols) or 'none'})")
    unknown = [c for c in cols if c != "pattern" and c not in types]
    if unknown:
        raise BatchError(f"{path}: unknown column(s) {', '.join(unknown)}; columns are 'pattern' and option names "
                         "(body, fabric, cell_cm, seed, ...; see `seamsim batch --help`)")
    jobs = []
    for i, raw in enumerate(reader, start=2):  # row 1 is the header
        row = {(k or "").strip(): (v or "") for k, v in raw.items()}
        pat = row.get("pattern", "").strip()
        where = (path.parent / pat) if pat else path
        if pat and not where.exists() and resolve_pattern_path(pat).exists():
            where = resolve_pattern_path(pat)  # a bundled pattern's name
        job = Job(source=f"{path}:{i}", pattern=where.resolve(), row=i, options=dict(base))
        try:
            if not pat:
                raise ValueError("the pattern cell is empty")
            for k, v in row.items():
                if k != "pattern" and v.strip():
                    job.options[k] = _cell_value(k, v, types)
            if row.get("body", "").strip():
                job.options["body"] = _absolute_body(job.options["body"], path.parent)
            options_from_flat(job.options)  # bounds and choices, as the engine checks them
        except ValueError as e:
            job.error = f"manifest row {i}: {e}"
        jobs.append(job)
    return jobs


def collect_jobs(inputs: Iterable[str], base: dict[str, Any]) -> list[Job]:
    """Jobs of every input: pattern files (ours or GarmentCode specifications), bundled pattern
    names, folders (their pattern JSON files, recursively), globs and manifest CSVs."""
    from engine.catalogue import resolve_pattern_path
    base = dict(base)
    base["body"] = _absolute_body(base.get("body", "default"), Path.cwd())
    jobs: list[Job] = []
    for arg in inputs:
        if glob.has_magic(arg):
            paths = [Path(h) for h in sorted(glob.glob(arg, recursive=True))]
            if not paths:
                raise BatchError(f"{arg}: no file matches")
        else:
            p = resolve_pattern_path(arg)
            if not p.exists():
                raise BatchError(f"{arg}: no such file or folder (nor a bundled pattern)")
            paths = [p]
        for p in paths:
            if p.is_dir():
                found = [f for f in sorted(p.rglob("*.json")) if _is_pattern_file(f)]
                if not found and not glob.has_magic(arg):
                    raise BatchError(f"{arg}: no pattern files in this folder")
                jobs += [Job(source=str(f), pattern=f.resolve(), options=dict(base)) for f in found]
            elif p.suffix.lower() == ".csv":
                jobs += read_manifest(p, base)
            else:
                jobs.append(Job(source=arg if len(paths) == 1 else str(p), pattern=p.resolve(), options=dict(base)))
    return jobs


def _error_id(job: Job) -> str:
    return "error-" + hashlib.sha256(job.source.encode()).hexdigest()[:14]


def name_jobs(jobs: list[Job]) -> None:
    """Fill each job's id (its result's name); a job whose files cannot be read gets an error."""
    from engine.options import options_from_flat
    for j in jobs:
        if not j.error:
            try:
                data = j.pattern.read_bytes()
            except OSError as e:
                j.error = f"{j.pattern}: cannot read ({e.strerror or e})"
            else:
                try:
                    options_from_flat(j.options)
                    j.id = job_id(data, j.options)
                except ValueError as e:  # a bad flag value
                    j.error = str(e)
                except OSError as e:  # a body mesh that cannot be read
                    j.error = f"body {j.body}: cannot read ({e.strerror or e})"
        if j.error:
            j.id = _error_id(j)


def spec_of(job: Job) -> dict[str, Any]:
    """What a worker needs of a job (plain data: it is pickled to the process or the Ray task)."""
    return {"id": job.id, "source": job.source, "pattern": str(job.pattern), "options": dict(job.options),
            "engine": engine_build()}
