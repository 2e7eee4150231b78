"""Writes a benchmark's figures into a marked section of ``docs/results.md``.

Every benchmark script takes ``--report [PATH]`` (default ``docs/results.md``). Without it a
script only prints; with it, what the script printed (or a table it builds) replaces the
section ``<!-- BEGIN name --> ... <!-- END name -->`` of that file, stamped with the command
that produced it, the date, the commit and the machine (cores, torch threads, device). A
section that is not in the file yet is appended. So one rerun of a script refreshes its
figures, and ``python benchmarks/run_all.py --full`` refreshes them all.

Reporting is opt-in so that exploratory runs (other sizes, ``--set`` overrides) do not
replace the documented figures by accident; the section name includes the variant a run
measured (e.g. ``slam-640x480-gs4_5iters``), so variants get sections of their own.
"""

from __future__ import annotations

import argparse
import datetime
import io
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results.md"

HEADER = """# Results

Measured figures of GS4, written by the benchmark scripts in `benchmarks/`. Each section
names the command that printed it, when, and on what machine. Refresh one section by
rerunning its command with `--report`; refresh all with `python benchmarks/run_all.py --full`.
"""

_NAME = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")


def add_report_argument(parser: argparse.ArgumentParser) -> None:
    """``--report [PATH]``: also write this run's figures into PATH (default docs/results.md)."""
    parser.add_argument(
        "--report", nargs="?", type=Path, const=RESULTS, default=None, metavar="PATH",
        help=f"also write the figures into their section of PATH (default {RESULTS.relative_to(ROOT)})",
    )


def section_name(*parts: object) -> str:
    """A section name from parts such as ("slam", "640x480", "gs4_5iters"): lower case,
    joined by "-", anything but letters, digits, "_" and "." turned into "_"; empty parts
    are left out."""
    words = [re.sub(r"[^a-z0-9_.]+", "_", str(p).lower()).strip("_") for p in parts]
    return "-".join(w for w in words if w)


def command_line(argv: list[str] | None = None) -> str:
    """The command that ran, as a user would type it from the repository root, without
    the ``--report`` argument (which only says where the figures went)."""
    argv = list(sys.argv if argv is None else argv)
    script = Path(argv[0]).resolve()
    try:
        shown = str(script.relative_to(ROOT))
    except ValueError:
        shown = argv[0]
    rest, skip = [], False
    for i, a in enumerate(argv[1:], 1):
        if skip:
            skip = False
            continue
        if a == "--report":
            nxt = argv[i + 1] if i + 1 < len(argv) else ""
            skip = bool(nxt) and not nxt.startswith("-")
            continue
        if a.startswith("--report="):
            continue
        rest.append(a)
    return " ".join(["python", shown, *(shlex.quote(a) for a in rest)])


def machine() -> str:
    """Cores, torch threads, device and load: what a reader needs to weigh a timing."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    parts = [f"{os.cpu_count()} cores ({usable} usable)"]
    try:
        import torch

        n = torch.get_num_threads()
        parts.append(f"{n} torch thread{'s' if n != 1 else ''}")
        if torch.cuda.is_available():
            parts.append(f"GPU {torch.cuda.get_device_name(0)}")
        else:
            parts.append("CPU only")
    except ImportError:  # a script that never imports torch
        parts.append("CPU")
    parts.append(f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}")
    parts.append(f"load average {os.getloadavg()[0]:.1f} at the end")
    return ", ".join(parts)


def _commit() -> str:
    try:
        out = subprocess.run(["git", "-C", str(ROOT), "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown commit"
    return out.stdout.strip() or "unknown commit"


def stamp(command: str) -> str:
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return f"Command: `{command}`  \nRun {now}, commit {_commit()}; {machine()}."


def update_section(name: str, markdown: str, command: str, *, title: str | None = None, path: Path = RESULTS) -> Path:
    """Replace (or append) section ``name`` of ``path`` with ``markdown``, stamped with
    ``command``, the date, the commit and the machine. ``title`` becomes the section's
    heading (default: the name). Returns the path written."""
    if not _NAME.match(name):
        raise ValueError(f"section name {name!r}: expected lower-case letters, digits, '_', '.', '-'")
    path = Path(path)
    begin, end = f"<!-- BEGIN {name} -->", f"<!-- END {name} -->"
    body = f"{begin}\n## {title or name}\n\n{stamp(command)}\n\n{markdown.strip()}\n{end}"
    text = path.read_text() if path.is_file() else HEADER
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    if pattern.search(text):
        text = pattern.sub(lambda _: body, text, count=1)
    else:
        text = text.rstrip("\n") + "\n\n" + body + "\n"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def text_to_markdown(text: str) -> str:
    """Printed output as markdown: lines starting with "|" stay (they are tables), runs of
    other lines go into fenced text blocks, blank lines between blocks are dropped."""
    out: list[str] = []
    block: list[str] = []

    def flush() -> None:
        while block and not block[-1].strip():
            block.pop()
        if block:
            out.extend(["```text", *block, "```", ""])
        block.clear()

    table = False
    for line in text.splitlines():
        if line.startswith("|"):
            flush()
            table = True
            out.append(line)
            continue
        if table:
            out.append("")
            table = False
        if block or line.strip():
            block.append(line.rstrip())
    flush()
    return "\n".join(out).strip() + "\n"


class _Tee(io.TextIOBase):
    def __init__(self, stream) -> None:
        self.stream, self.copy = stream, io.StringIO()

    def write(self, s: str) -> int:
        self.copy.write(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()


class Capture:
    """Keeps a copy of what the script prints from here on; :meth:`write` puts it into
    section ``name`` of ``path`` (tables as tables, the rest as text). With ``path`` None
    (no ``--report``) it does nothing, so a script creates one unconditionally:

        rep = Capture(args.report, section_name("tracking", ...), title="Tracking")
        ...  # the script's prints
        rep.write()

    A script that fails before :meth:`write` leaves the results file as it was."""

    def __init__(self, path: Path | None, name: str, *, title: str | None = None, command: str | None = None) -> None:
        self.path, self.name, self.title = path, name, title
        self.command = command or command_line()
        self._tee = None
        if path is not None:
            self._tee = _Tee(sys.stdout)
            sys.stdout = self._tee

    def write(self, extra_markdown: str = "") -> None:
        """Stop copying and write the section (``extra_markdown`` goes after the printed output)."""
        if self._tee is None:
            return
        sys.stdout = self._tee.stream
        markdown = text_to_markdown(self._tee.copy.getvalue()) + ("\n" + extra_markdown if extra_markdown else "")
        self._tee = None
        written = update_section(self.name, markdown, self.command, title=self.title, path=self.path)
        print(f"[report] section {self.name!r} written to {written}", flush=True)
