"""What every benchmark shares: common arguments, ``synth`` takes filmed from mocap clips, and
``Table``, which prints a markdown table and keeps its rows for ``results/NAME.json``."""

from __future__ import annotations

import argparse
import contextlib
import datetime
import io
import json
import os
import platform
import re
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


def prepared_takes(takes: list[dict], weights, refit_init: bool = False) -> list[tuple]:
    """Rendered takes (training.dataset's video takes) made ready for the robust optimization as
    capture would reach it: (take, its body, its true silhouettes, HybridNet's motion on its
    initial fit, its true joints (T, 15, 3)) each. ``refit_init`` redoes the take's initial fit
    as capture does (the detector's keypoint definitions and the world landmarks' votes)."""
    from challencap_blender.core.detect.observations import Observations
    from challencap_blender.core.detect.silhouette import Silhouettes
    from challencap_blender.core.fit.monocular import fit_monocular
    from challencap_blender.core.hybridnet.network import (
        canonical_hemisphere,
        correct_motion,
        load_generator,
        take_world_map,
        trained_confidence,
    )  # fmt: skip
    from challencap_blender.core.model.body import PHENOTYPES, anny_template
    from challencap_blender.core.model.landmarks import keypoint_offsets

    G, meta = load_generator(weights)
    hybrid_conf = "conf" if trained_confidence(meta) == "calibrated" else "visibility"
    bodies, out = {}, []
    for t in takes:
        key = tuple(t["phenotype"].tolist())
        if key not in bodies:
            bodies[key] = anny_template(**dict(zip(PHENOTYPES, key, strict=True)))
        body = bodies[key]
        sil = Silhouettes(t["masks"], float(t["mask_scale"]), tuple(int(v) for v in t["image_size"]))
        if refit_init:
            seen = Observations(t["keypoints"], t["conf"], world=t.get("world"))
            fit = fit_monocular(body.skeleton, t["K"], seen, keypoint_offsets=keypoint_offsets(body))
            t = {**t, "quats_init": canonical_hemisphere(fit.quats(body.skeleton)), "root_t_init": fit.root_t}
        c = t.get(hybrid_conf, t["conf"])  # error-model takes have only their simulated visibility
        q = correct_motion(t["quats_init"], c, G, world=take_world_map(t, body.skeleton))
        out.append((t, body, sil, q, body.skeleton.joints_from_quats(t["quats_gt"], t["root_t_gt"])))
    return out


def refine_take(take: dict, template, motion, confidence=None, options=None, silhouettes=None):
    """The robust optimization of ``motion`` = (quats (T, 15, 4), root_t (T, 3)) on a rendered
    take (training.dataset's video takes) as capture runs it: the take's keypoints with
    ``confidence`` (T, 15) (default: its C), its true silhouettes (or ``silhouettes``),
    mediapipe's world joints, and the feet's contacts from its landmarks. The RefineResult."""
    from challencap_blender.core.detect.observations import Observations
    from challencap_blender.core.detect.silhouette import Silhouettes
    from challencap_blender.core.optimize.refine import refine_motion
    from challencap_blender.core.pipeline.stages import take_contacts
    from challencap_blender.references.synthetic_takes import FPS

    quats, root_t = motion
    if silhouettes is None:
        silhouettes = Silhouettes(take["masks"], float(take["mask_scale"]), tuple(int(v) for v in take["image_size"]))
    contacts, ground = take_contacts(
        template, quats, root_t, take.get("landmarks"), take.get("landmarks_world"), take["keypoints"], FPS
    )
    seen = Observations(
        take["keypoints"], take["conf"] if confidence is None else confidence, world=take.get("world"),
        silhouettes=silhouettes, contacts=contacts,
    )  # fmt: skip
    return refine_motion(template, take["K"], quats, root_t, seen, options=options, ground=ground)


def column_means(rows: list[list[float]]) -> list[float | None]:
    """Each column's mean over ``rows``, NaNs left out; None for a column with no number."""
    import numpy as np

    return [float(np.nanmean(c)) if np.isfinite(c).any() else None for c in np.array(rows, float).T]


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
        return "\n".join([self.title, "", self.body_markdown()])

    def body_markdown(self) -> str:
        """The table alone as markdown (header, rule, rows): what the docs copy."""
        fmt = [self.formats.get(c) for c in self.columns]
        head = "| " + " | ".join(self.columns) + " |"
        rule = "|" + "|".join("---" if i == 0 else "---:" for i in range(len(self.columns))) + "|"
        body = [
            "| "
            + " | ".join(format(v, f) if f and v is not None else _cell(v) for v, f in zip(r, fmt, strict=False))
            + " |"
            for r in self.rows
        ]
        return "\n".join([head, rule, *body])

    def print(self) -> None:
        print(self.markdown() + "\n", flush=True)

    def as_dict(self) -> dict:
        return {"title": self.title, "columns": self.columns, "formats": self.formats, "rows": self.rows}

    @classmethod
    def from_dict(cls, d: dict) -> Table:
        """The Table a results file keeps (``as_dict``)."""
        return cls(d["title"], list(d["columns"]), dict(d.get("formats") or {}), [list(r) for r in d["rows"]])


class Results:
    """A benchmark's record: its tables and notes, written to ``results/NAME.json`` with the
    commit, the machine, the arguments and the date."""

    def __init__(self, name: str, args: argparse.Namespace | dict | None = None, module: str | None = None):
        self.name, self.tables, self.notes = name, [], []
        self.module = module or name  # the benchmark's module, where ``name`` adds a variant's suffix
        self.commit = commit()  # the code that runs, taken before it runs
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
            "command": f"python -m scripts.bench.{self.module} " + " ".join(sys.argv[1:]),
            "commit": self.commit,
            "machine": machine(),
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "arguments": self.args,
            "tables": [t.as_dict() for t in self.tables],
            "notes": self.notes,
        }
        path.write_text(json.dumps(record, indent=1, default=str) + "\n")
        print(f"wrote {path.relative_to(ROOT) if path.is_relative_to(ROOT) else path}", file=sys.stderr)
        return path


def _number(cell: str):
    """A table cell as a number where it is one ('12.5', '+3%', '1,000'), else the text."""
    text = cell.strip().strip("*")
    plain = text.replace(",", "").rstrip("%")
    if re.fullmatch(r"[+-]?(\d+(\.\d*)?|\.\d+)([eE][+-]?\d+)?", plain):
        return float(plain) if any(c in plain for c in ".eE") else int(plain)
    return None if text == "-" else text


def parse_markdown(name: str, text: str, args: dict | None = None) -> Results:
    """A Results from a report printed as markdown: every table (its title the line above it)
    with its cells as numbers where they are numbers, and every other line as a note."""
    results = Results(name, args or {})
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("|") and i + 1 < len(lines) and re.fullmatch(r"\|[\s:|-]+\|?", lines[i + 1]):
            title = next((lines[k] for k in range(i - 1, -1, -1) if lines[k].strip()), "")
            if results.notes and results.notes[-1] == title:
                results.notes.pop()
            columns = [c.strip() for c in lines[i].strip().strip("|").split("|")]
            table = Table(title, columns)
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                cells = [_number(c) for c in lines[i].strip().strip("|").split("|")]
                table.rows.append(cells)
                i += 1
            results.tables.append(table)
            continue
        if lines[i].strip():
            results.notes.append(lines[i])
        i += 1
    return results


class _Tee(io.TextIOBase):
    def __init__(self, stream):
        self.stream, self.buffer_ = stream, io.StringIO()

    def write(self, text: str) -> int:
        self.buffer_.write(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


@contextlib.contextmanager
def recorded(name: str):
    """Run a benchmark that prints its report as markdown: what it prints still goes to stdout,
    and on success its tables and lines are kept in results/NAME.json (parse_markdown), with the
    command line it ran with."""
    tee, started_at = _Tee(sys.stdout), commit()
    with contextlib.redirect_stdout(tee):
        yield
    results = parse_markdown(name, tee.buffer_.getvalue(), {"argv": sys.argv[1:]})
    results.commit = started_at
    results.write()


#: where a docs page copies a results table: ``<!-- results: results/NAME.json#INDEX -->``
_MARKER = re.compile(r"<!-- results: (results/[\w.-]+\.json)#(\d+) -->")


def results_tables(text: str) -> list[tuple[str, int, str, str]]:
    """The results tables a markdown page copies: (results file, table index, the command line
    that names them, the table as the page has it), in the page's order."""
    lines, out = text.splitlines(), []
    for i, line in enumerate(lines):
        m = _MARKER.search(line)
        if not m:
            continue
        j = i + 1
        command = lines[j] if j < len(lines) else ""
        while j < len(lines) and not lines[j].startswith("|"):
            j += 1
        k = j
        while k < len(lines) and lines[k].startswith("|"):
            k += 1
        out.append((m.group(1), int(m.group(2)), command, "\n".join(lines[j:k])))
    return out


def refresh_tables(path: Path) -> str:
    """``path``'s text with every results table it copies rewritten from its results file, and the
    line under each marker naming the command and the file."""
    lines = path.read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = _MARKER.search(lines[i])
        out.append(lines[i])
        i += 1
        if not m:
            continue
        record = json.loads((ROOT / m.group(1)).read_text())
        table = Table.from_dict(record["tables"][int(m.group(2))])
        machine = record["machine"]
        made = f"{record['commit'][:7]}, {machine['cpu']}, {machine['cores']} cores, {record['date'][:10]}"
        out.append(f"`.venv/bin/{record['command'].strip()}` → `{m.group(1)}` ({made})")
        out.append("")
        if i < len(lines) and lines[i].startswith("`.venv/bin/python -m scripts.bench."):
            i += 1  # the command line this wrote before
        while i < len(lines) and not lines[i].strip() and i + 1 < len(lines) and lines[i + 1].startswith("|"):
            i += 1
        while i < len(lines) and lines[i].startswith("|"):
            i += 1
        out.extend(table.body_markdown().splitlines())
        if i < len(lines) and lines[i].strip():
            out.append("")
    return "\n".join(out) + "\n"


if __name__ == "__main__":  # python -m scripts.bench.harness PAGE.md ...: refresh the pages' results tables
    if not sys.argv[1:] or sys.argv[1] in ("-h", "--help"):
        raise SystemExit("usage: python -m scripts.bench.harness PAGE.md ...  (rewrites their results tables)")
    for page in sys.argv[1:]:
        Path(page).write_text(refresh_tables(Path(page)))
        print(f"refreshed {page}")
