"""Log manifests (``gtrac-id/manifest/1``): what each log of a folder holds.

A manifest is a YAML (or JSON) file, usually ``manifest.yaml`` beside the logs, that
names each log's kind (``real`` or ``twin``), its test, the test kind and setpoints,
and optionally a window that overrides the one the analysis would find::

    schema: gtrac-id/manifest/1
    true_parameters: {mass_kg: 5300.0}      # optional: the parameters that made synthetic logs
    logs:
    - log: real/turn_20_0.asc.gz            # relative to the manifest's folder
      kind: real
      test: turn_20_0
      test_kind: turn
      setpoints: {front_deg: 20.0, rear_deg: 0.0, speed_mps: 1.5}
      window_s: [30.0, 95.0]                # optional, log time, seconds

Logs that a manifest does not list count as ``real`` with no test label.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from gtrac_id.errors import UsageError

__all__ = [
    "MANIFEST_SCHEMA",
    "ManifestEntry",
    "Manifest",
    "load_manifest",
    "find_manifest",
]

MANIFEST_SCHEMA = "gtrac-id/manifest/1"
MANIFEST_NAMES = ("manifest.yaml", "manifest.yml", "manifest.json")
KINDS = ("real", "twin")


@dataclass(frozen=True)
class ManifestEntry:
    """One log of a manifest.

    Attributes
    ----------
    log : Path
        The log's path (resolved against the manifest's folder).
    kind : str
        ``real`` or ``twin``.
    test : str or None
        Test name (e.g. ``turn_20_0``).
    test_kind : str or None
        ``turn``, ``min_turn_radius``, ``acceleration``, ``identification`` or ``other``.
    setpoints : dict
        ``front_deg``, ``rear_deg`` (degrees) and ``speed_mps`` where given.
    window_s : tuple of float or None
        Start and end of the test window, log time, seconds (overrides the analysis).
    extra : dict
        Every other key of the entry, as written.
    """

    log: Path
    kind: str = "real"
    test: str | None = None
    test_kind: str | None = None
    setpoints: dict[str, float] = field(default_factory=dict)
    window_s: tuple[float, float] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Manifest:
    """A parsed manifest: its path, entries and the true parameters of synthetic logs."""

    path: Path
    entries: tuple[ManifestEntry, ...]
    true_parameters: dict[str, float] = field(default_factory=dict)
    model: str | None = None

    def entry_for(self, log: str | Path) -> ManifestEntry | None:
        """The entry of ``log`` (any path to the same file), or None."""
        target = _key(Path(log))
        for entry in self.entries:
            if _key(entry.log) == target:
                return entry
        return None

    def logs(self, kind: str | None = None) -> list[Path]:
        """The listed logs (of one kind when given), in manifest order."""
        return [e.log for e in self.entries if kind is None or e.kind == kind]


def _key(path: Path) -> str:
    try:
        return str(path.resolve())
    except OSError:  # pragma: no cover - unusual file systems
        return str(path.absolute())


def _window(value: Any, path: Path, log: str) -> tuple[float, float] | None:
    if value is None:
        return None
    try:
        start, end = (float(v) for v in value)
    except (TypeError, ValueError):
        raise UsageError(f"{path}: log {log!r}: window_s must be [start, end] in seconds") from None
    if not end > start:
        raise UsageError(f"{path}: log {log!r}: window_s end {end} is not after start {start}")
    return start, end


def load_manifest(path: str | Path) -> Manifest:
    """Read a manifest file.

    Parameters
    ----------
    path : str or Path
        A ``gtrac-id/manifest/1`` YAML or JSON file.

    Raises
    ------
    UsageError
        When the file cannot be read or is not a manifest (one line naming the file).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{path}: cannot read manifest: {exc.strerror or exc}") from None
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
        else:
            import yaml

            doc = yaml.safe_load(text)
    except Exception as exc:  # yaml and json raise their own trees
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UsageError(f"{path}: not a valid manifest: {first}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("logs"), list):
        raise UsageError(f"{path}: not a manifest (expected a mapping with a 'logs' list)")
    schema = doc.get("schema", MANIFEST_SCHEMA)
    if schema != MANIFEST_SCHEMA:
        raise UsageError(f"{path}: unsupported manifest schema {schema!r} (expected {MANIFEST_SCHEMA})")
    base = path.parent
    entries = []
    for i, item in enumerate(doc["logs"]):
        if not isinstance(item, dict) or "log" not in item:
            raise UsageError(f"{path}: logs[{i}] has no 'log' path")
        log = str(item["log"])
        kind = str(item.get("kind", "real"))
        if kind not in KINDS:
            raise UsageError(f"{path}: log {log!r}: kind {kind!r} is not one of {', '.join(KINDS)}")
        setpoints = item.get("setpoints") or {}
        if not isinstance(setpoints, dict):
            raise UsageError(f"{path}: log {log!r}: setpoints must be a mapping")
        known = {"log", "kind", "test", "test_kind", "setpoints", "window_s"}
        entries.append(
            ManifestEntry(
                log=(base / log),
                kind=kind,
                test=None if item.get("test") is None else str(item["test"]),
                test_kind=None if item.get("test_kind") is None else str(item["test_kind"]),
                setpoints={str(k): float(v) for k, v in setpoints.items() if v is not None},
                window_s=_window(item.get("window_s"), path, log),
                extra={k: v for k, v in item.items() if k not in known},
            )
        )
    true = doc.get("true_parameters") or {}
    return Manifest(
        path=path,
        entries=tuple(entries),
        true_parameters={str(k): float(v) for k, v in true.items()},
        model=doc.get("model"),
    )


def find_manifest(paths: Iterable[str | Path]) -> Path | None:
    """The manifest that applies to the given logs or folders, or None.

    A folder's own ``manifest.yaml`` applies to it; for a file, the nearest manifest in
    its folder or a parent folder that lists the file.

    The rule is the one of ``--manifest``: a manifest found beside the logs (in the
    folder given, or in a log's own folder) that does not load (YAML or JSON it cannot
    parse, a ``!!python`` tag, a bad entry) is an error with one line, never passed over.
    Further up, a file of that name that is plainly someone else's (it parses, but holds
    no ``logs`` list and no gtrac-id schema, as a web app's ``manifest.json``) is passed
    over; one that claims to be a manifest and does not load is an error too.

    Raises
    ------
    UsageError
        A manifest met on the way does not load (one line naming it).
    """
    for p in (Path(p) for p in paths):
        own = p.resolve() if p.is_dir() else p.resolve().parent
        folders = [p] if p.is_dir() else []
        folders += list(p.resolve().parents)
        for folder in folders:
            for name in MANIFEST_NAMES:
                candidate = folder / name
                if candidate.is_file():
                    if p.is_dir() and folder == p:
                        load_manifest(candidate)  # a broken one is an error here, as later
                        return candidate
                    try:
                        manifest = load_manifest(candidate)
                    except UsageError:
                        if Path(folder).resolve() != own and _someone_elses(candidate):
                            continue
                        raise
                    if manifest.entry_for(p) is not None:
                        return candidate
    return None


def _someone_elses(path: Path) -> bool:
    """Whether a file named like a manifest parses as a document that is no gtrac-id
    manifest at all (no ``logs`` list, no gtrac-id schema)."""
    try:
        text = path.read_text(encoding="utf-8")
        if path.suffix.lower() == ".json":
            doc = json.loads(text)
        else:
            import yaml

            doc = yaml.safe_load(text)
    except Exception:  # noqa: BLE001 - it does not parse: it claims nothing, it is broken
        return False
    if not isinstance(doc, dict):
        return True
    schema = doc.get("schema")
    return "logs" not in doc and not (isinstance(schema, str) and schema.startswith("gtrac-id/"))
