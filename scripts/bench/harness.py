"""What every benchmark shares: common arguments, ``synth`` takes filmed from mocap clips, and
``Table``, which prints a markdown table and keeps its rows for ``results/NAME.json``."""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "results"


def add_frames(parser: argparse.ArgumentParser, default=None, help: str = "frames (A:B of the clip)") -> None:
    """``--frames``: a frame range or count, as each benchmark reads it."""
    parser.add_argument("--frames", default=default, type=type(default) if default is not None else None, help=help)


def add_every(parser: argparse.ArgumentParser, default: int, help: str = "every k-th take") -> None:
    """``--every K``: a subset of the takes, for a quicker run."""
    parser.add_argument("--every", type=int, default=default, help=help)


def add_out(parser: argparse.ArgumentParser, default=None, help: str = "where the outputs go") -> None:
    """``--out PATH``."""
    parser.add_argument("--out", type=Path, default=default, required=default is None, help=help)


def film(folder: Path, clips: list[str], size: str | None = None) -> list[Path]:
    """``synth`` takes of the DeepMimic ``clips`` under ``folder`` (seed = their order; ``size``
    'WxH' or the synth default), as a user films them: one take folder per clip."""
    takes = []
    for seed, clip in enumerate(clips):
        take = folder / clip
        command = [sys.executable, "-m", "challencap_blender", "synth", "--clip", clip, "--out", str(take)]
        command += ["--seed", str(seed), "--quiet"] + (["--size", size] if size else [])
        subprocess.run(command, check=True, capture_output=True)
        takes.append(take)
    return takes


def commit() -> str:
    """The checkout's commit (with '+changes' where the tree is dirty), or 'unknown'."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True)
        dirty = subprocess.run(["git", "status", "--porcelain", "-uno"], cwd=ROOT, capture_output=True, text=True)
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")


def machine() -> dict:
    """The CPU model, its cores as this process sees them, the OS and Python."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": model, "cores": cores, "system": platform.platform(), "python": platform.python_version()}


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.1f}" if abs(value) >= 1 or value == 0 else f"{value:.3g}"
    return "-" if value is None else str(value)


@dataclass
class Table:
    """A markdown table with a title: ``add`` rows (a value per column, floats formatted with one
    decimal unless ``formats`` says otherwise), ``print`` it; ``Results.write`` keeps it."""

    title: str
    columns: list[str]
    formats: dict[str, str] = field(default_factory=dict)
    rows: list[list] = field(default_factory=list)

    def add(self, *values) -> None:
        """One row, a value per column."""
        if len(values) != len(self.columns):
            raise ValueError(f"{self.title}: {len(values)} values for {len(self.columns)} columns")
        self.rows.append(list(values))

    def markdown(self) -> str:
        """The table as markdown, its title above it."""
        fmt = [self.formats.get(c) for c in self.columns]
        head = "| " + " | ".join(self.columns) + " |"
        rule = "|" + "|".join("---" if i == 0 else "---:" for i in range(len(self.columns))) + "|"
        body = [
            "| "
            + " | ".join(format(v, f) if f and v is not None else _cell(v) for v, f in zip(r, fmt, strict=False))
            + " |"
            for r in self.rows
        ]
        return "\n".join([self.title, "", head, rule, *body])

    def print(self) -> None:
        print(self.markdown() + "\n", flush=True)

    def as_dict(self) -> dict:
        return {"title": self.title, "columns": self.columns, "rows": self.rows}


class Results:
    """A benchmark's record: its tables and notes, written to ``results/NAME.json`` with the
    commit, the machine, the arguments and the date."""

    def __init__(self, name: str, args: argparse.Namespace | dict | None = None):
        self.name, self.tables, self.notes = name, [], []
        self.args = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args or {}).items()} if not isinstance(
            args, dict
        ) else args  # fmt: skip

    def table(self, title: str, columns: list[str], formats: dict[str, str] | None = None) -> Table:
        """A new table, kept for the record."""
        t = Table(title, columns, formats or {})
        self.tables.append(t)
        return t

    def note(self, text: str) -> None:
        """A line of text beside the tables (printed now, kept in the record)."""
        print(text, flush=True)
        self.notes.append(text)

    def write(self, folder: Path = RESULTS) -> Path:
        """``folder/NAME.json``; returns its path."""
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / f"{self.name}.json"
        record = {
            "benchmark": self.name,
            "command": f"python -m scripts.bench.{self.name} " + " ".join(sys.argv[1:]),
            "commit": commit(),
            "machine": machine(),
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "arguments": self.args,
            "tables": [t.as_dict() for t in self.tables],
            "notes": self.notes,
        }
        path.write_text(json.dumps(record, indent=1, default=str) + "\n")
        print(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}", file=sys.stderr)
        return path
