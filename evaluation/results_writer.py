"""`docs/results.md`: written only by `drivever benchmark` / `quickstart`, never by hand.

The document starts with what reproduces it (the exact command line, the code revision, the seeds and the
scale's parameters), then the machine and the wall time of every stage, then the result sections the report
built. Figures are copied beside it (`<stem>_figures/`) and linked relatively, so the folder can move.
"""
from __future__ import annotations

import datetime as _dt
import os
import platform
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

from scenes.atomic import atomic_open

PACKAGES = ("numpy", "scipy", "torch", "onnx", "onnxruntime", "cv2", "shapely", "sklearn", "matplotlib")


def machine_info() -> dict:
    """CPU, cores, memory, OS, Python and the versions of the packages the benchmark uses."""
    info = {"platform": platform.platform(), "python": platform.python_version(), "machine": platform.machine(),
            "cpu": platform.processor() or "unknown", "logical_cores": os.cpu_count()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                info["memory_gib"] = round(int(line.split()[1]) / 2**20, 1)
                break
    except OSError:
        pass
    try:
        info["available_cores"] = len(os.sched_getaffinity(0))
    except AttributeError:
        pass
    versions = {}
    for name in PACKAGES:
        mod = sys.modules.get(name)
        if mod is None:
            try:
                mod = __import__(name)
            except ImportError:
                continue
        versions[name] = str(getattr(mod, "__version__", "?"))
    info["packages"] = versions
    return info


def code_revision(repo: str | os.PathLike | None = None, ignore: tuple[str | os.PathLike, ...] = ()) -> str:
    """`git describe`-like revision of the checkout (read only), '+ local changes' when dirty; 'unknown' without git.

    `ignore`: paths whose changes do not count (the results document and figures being written)."""
    repo = Path(repo) if repo else Path(__file__).resolve().parents[1]
    excludes = []
    for p in ignore:
        try:
            excludes.append(f":(exclude){Path(p).resolve().relative_to(repo.resolve()).as_posix()}")
        except ValueError:  # outside the checkout: cannot make it dirty
            pass
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=repo, capture_output=True, text=True,
                              timeout=10)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", "."] + excludes,
                               cwd=repo, capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + (" + local changes" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _fmt_s(s: float) -> str:
    return f"{s:.1f} s" if s < 120 else f"{s / 60:.1f} min"


def total_seconds(records) -> float:
    """The stages' wall time: stages that ran side by side (the same group and group wall time, Run.stage_group)
    count once, with the group's wall time."""
    groups = {(r.group, r.group_seconds) for r in records if r.group is not None}
    return sum(r.seconds for r in records if r.group is None) + sum(g for _, g in groups)


def stage_table(records) -> str:
    """Wall time per stage: when the outputs were made, and what this invocation spent on it (side-by-side stages
    say so; the total counts their group's wall time once). The commands are listed in full by `command_list`."""
    lines = ["| stage | wall time (when made) | this run | commands |", "|---|---:|---|---|"]
    for r in records:
        now = f"reused ({r.seconds_now:.1f} s check)" if r.skipped else "ran"
        if r.group is not None:
            now += f"; side by side in {r.group} ({_fmt_s(r.group_seconds)} together)"
        names = sorted({c[1] for c in r.commands if len(c) > 1})
        what = f"{len(r.commands)} x " if len(r.commands) > 1 else ""
        lines.append(f"| {r.name} | {_fmt_s(r.seconds)} | {now} | {what}{', '.join(f'`{n}`' for n in names)} |")
    lines.append(f"| **all stages** | **{_fmt_s(total_seconds(records))}** | | |")
    return "\n".join(lines)


def command_list(records, run_dir: str) -> str:
    """Every command the stages ran, in order, as a shell script run inside the run folder."""
    out = ["```bash", f"cd {shlex.quote(str(run_dir))}"]
    for r in records:
        out.append(f"# {r.name}")
        out += [" ".join(shlex.quote(a) for a in c) for c in r.commands]
    return "\n".join(out + ["```"])


def write_results(path: str | os.PathLike, *, title: str, command_line: list[str], seeds: dict, scale: dict,
                  records, sections: list[tuple[str, str]], figures: list[Path] = (), wall_s: float,
                  notes: list[str] = (), machine: dict | None = None, run_dir: str | os.PathLike = "RUN_DIR") -> Path:
    """Write the results document atomically; returns its path.

    Args:
        sections: (heading, Markdown body) in order; bodies may link figures by file name (`FIG:name.png`), which
            become links into the copied figure folder.
        figures: PNGs to copy beside the document.
    """
    path = Path(path)
    fig_dir = path.parent / f"{path.stem}_figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    for f in figures:
        shutil.copyfile(f, fig_dir / Path(f).name)
    machine = machine or machine_info()
    now = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    out = [f"# {title}", "",
           "_Written by the command below; nothing here is typed by hand. Rerun it to regenerate this file._", "",
           "```bash", " ".join(shlex.quote(a) for a in command_line), "```", "",
           f"- finished: {now}; total wall time of this invocation: **{_fmt_s(wall_s)}**",
           f"- code revision: `{code_revision(ignore=(path, fig_dir))}`",
           "- seeds: " + ", ".join(f"{k} {v}" for k, v in seeds.items()),
           f"- machine: {machine.get('cpu')}, {machine.get('available_cores', machine.get('logical_cores'))} cores "
           f"available ({machine.get('logical_cores')} logical), {machine.get('memory_gib', '?')} GiB, "
           f"{machine.get('platform')}, Python {machine.get('python')}",
           "- packages: " + ", ".join(f"{k} {v}" for k, v in machine.get("packages", {}).items()), ""]
    for n in notes:
        out.append(f"> {n}")
        out.append("")
    out += ["## Wall time per stage", "", stage_table(records), ""]
    out += ["## The stages' commands", "", "What each stage ran, generated from the options it ran with (paths relative "
            "to the run folder). Run one by one, they redo the run: each command writes what its stage wrote.", "",
            command_list(records, run_dir), ""]
    out += ["## Parameters of this scale", "", "| parameter | value |", "|---|---|"]
    out += [f"| {k} | `{_json(v)}` |" for k, v in sorted(scale.items())] + [""]
    rel = fig_dir.name
    for heading, body in sections:
        out += [f"## {heading}", "", body.replace("FIG:", f"{rel}/"), ""]
    with atomic_open(path, "w") as f:
        f.write("\n".join(out).rstrip() + "\n")
    return path


def _json(obj) -> str:
    import json

    return json.dumps(obj, sort_keys=True, default=str)
